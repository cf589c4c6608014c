"""Process launcher for bench graphs (for labs without ``launch_ros``).

Starts every :class:`~free_bringup.graph.spec.NodeSpec` as its own process, finding the
executable through the ament index the way ``ros2 run`` does, with its parameters in a
generated ``--params-file``.  Ctrl-C / SIGTERM / SIGHUP stop the graph (SIGINT to every
node in order, SIGKILL to anything left 4.6 s later); the recorder is stopped last, so the
bag holds the other nodes' final messages.  If a required node dies the launcher names
it (with the last lines of its log), lets the rest run for ``--failure-grace`` seconds
(default 1 s — longer than the drivers' command watchdogs, so the bag shows the graph
going safe: e.g. the regulator venting after a controller crash), then stops the rest
and exits non-zero.  The run directory is checked (writable, disk space) before any
node starts.

    ./free launch sim [--config FILE] [--set controller.kp=20000] [--out DIR] [--paused] [--console]

The sim graph runs at once (realtime, sim.yaml) and records into a fresh run directory
``runs/<graph>-<time>``; ``--paused`` waits for ``sim/run`` (std_msgs/Bool, transient
local) before the first step.  Exit code: 0 after Ctrl-C / SIGTERM, 1 when a required node
died, 2 when the graph could not be started (config, run directory, executable).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

from free_bringup.graph.config import (  # noqa: F401 - re-exported: the launcher's config API
    DEFAULT_CONFIGS,
    GRAPH_SETTINGS,
    LaunchError,
    apply_overrides,
    arm_link_guard,
    config_dir,
    load_config,
    resolve_config,
)
from free_bringup.graph.liveness import describe_death  # noqa: F401 - re-exported: the front ends use it
from free_bringup.graph.preflight import RunDirError, preflight, runs_base, unique_run_dir
from free_bringup.graph.registry import GRAPHS
from free_bringup.graph.spec import NodeSpec, console_spec
from free_common import dds, network

# Shutdown order (design: controller first, regulator vents, recorder closes the bag last):
# the commanders stop first (no new pressure commands), then every other node (the drivers
# write 0 V on exit), then the recorders, which record until the others are gone.
STOP_FIRST = {('free_control', 'controller'), ('free_control', 'pressure_schedule'),
              ('free_drivers', 'module_commander'), ('free_recording', 'player')}
STOP_LAST = {('free_recording', 'recorder')}
FRONT_END_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
# the start-up handshake's environment variable, free_common.node_main.READY_ENV (spelled out:
# importing node_main would import rclpy into every front end, also the signal-only ones)
READY_ENV = 'FREE_READY_FD'
GO_ENV = 'FREE_GO_FD'        # armed start (free_common.node_main.wait_for_go): the go pipe's read end


class Interrupted(KeyboardInterrupt):
    """A front end (launcher, experiment runner) got SIGINT, SIGTERM or SIGHUP."""

    def __init__(self, signum: int, at: float | None = None):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.at = time.monotonic() if at is None else at   # when it arrived (time.monotonic)


def _say(msg: str) -> None:
    """One line on stderr, also from a signal handler: written to the descriptor directly —
    ``print`` there raises "reentrant call" when the handler interrupted another write to
    ``sys.stderr`` (a second Ctrl-C while the front end prints)."""
    try:   # after SIGHUP the terminal may be gone: never fail on the message
        sys.stderr.flush()
    except (OSError, ValueError, RuntimeError):
        pass
    try:
        os.write(2, (msg + '\n').encode(errors='replace'))
    except (OSError, ValueError):
        pass


class FrontEndSignals:
    """SIGINT, SIGTERM and SIGHUP of a front end: the first one stops the graph (in order),
    later ones are noted and ignored until it is stopped — a second Ctrl-C never orphans a
    node.  ``raising``: the first signal raises :class:`Interrupted` in the main thread
    (to leave a wait); otherwise it only sets :attr:`signum`.  Main thread only.

    Python runs a handler once for several deliveries of a signal that arrived before the
    main thread got to it (a starved front end on a loaded machine, Ctrl-C twice): the
    C-level handler's wakeup byte (:func:`signal.set_wakeup_fd`) is written per delivery,
    so every signal is counted and the operator's second Ctrl-C is still acknowledged."""

    def __init__(self, raising: bool = False):
        self.raising = raising
        self.signum: int | None = None
        self.at: float | None = None   # time.monotonic() of the first signal: the stop counts from it
        self._old = {}
        self._pipe = None
        self._old_fd = -1

    def __enter__(self):
        self._old = {s: signal.signal(s, self._handler) for s in FRONT_END_SIGNALS}
        try:
            r, w = os.pipe()
            os.set_blocking(r, False)
            os.set_blocking(w, False)
            self._old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
            self._pipe = (r, w)
        except (OSError, ValueError):   # not the main thread, or no pipe: count handler runs only
            self._pipe = None
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        if self._pipe is not None:
            signal.set_wakeup_fd(self._old_fd)
            for fd in self._pipe:
                os.close(fd)
            self._pipe = None

    def _deliveries(self) -> int:
        """How many front-end signals arrived since the last call (at least 1: this one)."""
        if self._pipe is None:
            return 1
        got = b''
        try:
            while chunk := os.read(self._pipe[0], 64):
                got += chunk
        except BlockingIOError:
            pass
        wanted = {int(s) for s in FRONT_END_SIGNALS}
        return max(1, sum(1 for b in got if b in wanted))

    def _handler(self, signum, frame):
        n = self._deliveries()
        first = self.signum is None
        if first:
            self.signum = signum
            self.at = time.monotonic()
            n -= 1
        for _ in range(n):
            _say(f'stopping the graph, {signal.Signals(signum).name} ignored (wait for it to finish)')
        if first and self.raising:
            raise Interrupted(signum, self.at)


class _Shielded:
    """While the graph is being stopped, front-end signals are noted and ignored (the stop
    must complete: regulator vented, bag closed); no-op outside the main thread."""

    def __enter__(self):
        self._old = {}
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handler) for s in FRONT_END_SIGNALS}
        return self

    @staticmethod
    def _handler(signum, frame):
        _say(f'stopping the graph, {signal.Signals(signum).name} ignored (wait for it to finish)')

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)


def _make_child_setup():
    """``preexec_fn`` of every node: ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` in the child before
    exec (it survives exec), so a node dies with the launcher's forking thread even before
    its own :class:`free_common.node_main.ParentWatch` runs.  The libc function is looked
    up here, in the parent: the child only calls it."""
    if not sys.platform.startswith('linux'):
        return None
    try:
        import ctypes
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    term = int(signal.SIGTERM)

    def setup():
        prctl(1, term, 0, 0, 0)   # PR_SET_PDEATHSIG
    return setup


_child_setup = _make_child_setup()


def find_executable(package: str, executable: str) -> str:
    """Path of ``executable`` of ``package`` from the ament index (like ``ros2 run``)."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        prefix = get_package_prefix(package)
    except PackageNotFoundError as exc:
        raise LaunchError(f'package {package!r} not found in AMENT_PREFIX_PATH '
                          '(is ros2_ws built and install/setup.bash sourced? ./free does both)') from exc
    path = os.path.join(prefix, 'lib', package, executable)
    if not os.access(path, os.X_OK):
        raise LaunchError(f'executable {executable!r} not found in package {package!r} ({path})')
    return path


def bench_executables() -> list[tuple[str, str, str]]:
    """(package, executable, one-line description) of every executable of the bench's
    packages, from their installed entry points; the description is the first line of the
    entry module's docstring, read from its source (nothing is imported)."""
    import ast
    import importlib.metadata as md
    import importlib.util
    out = []
    for ep in md.entry_points(group='console_scripts'):
        dist = ep.dist.name.replace('-', '_') if ep.dist else ''
        if not dist.startswith('free_') or ep.name == 'free_bench':
            continue
        doc = ''
        try:
            spec = importlib.util.find_spec(ep.value.split(':')[0])
            if spec and spec.origin and spec.origin.endswith('.py'):
                with open(spec.origin, encoding='utf-8') as fh:
                    doc = _first_sentence(ast.get_docstring(ast.parse(fh.read())) or '')
        except (ImportError, OSError, SyntaxError, ValueError):
            doc = ''
        out.append((dist, ep.name, doc))
    return sorted(set(out))


def _first_sentence(doc: str, width: int = 88) -> str:
    """The docstring's first sentence on one line (``code`` marks dropped), at most ``width``."""
    para = ' '.join(doc.strip().split('\n\n')[0].split()).replace('``', '')
    import re
    text = re.split(r'\.\s+(?=[A-Z`])', para)[0].rstrip('.')
    return text if len(text) <= width else text[:width - 1].rstrip() + '…'


def _run_usage() -> str:
    lines = ['usage: ./free run PACKAGE EXECUTABLE [--ros-args -r __ns:=/free0 -p kp:=100 ...]',
             '(like `ros2 run`; executables are found through the ament index)', '', 'executables:']
    rows = bench_executables()
    w = max([len(f'{p} {e}') for p, e, _ in rows] + [10])
    lines += [f'  {f"{p} {e}":<{w}}  {d}' for p, e, d in rows]
    return '\n'.join(lines)


def run_main(argv=None) -> int:
    """``./free run PKG EXECUTABLE [args ...]``: the ``ros2 run`` of wheel-only installs.

    The executable is found through the ament index exactly like ``ros2 run`` does
    (``<prefix>/lib/<package>/<executable>``) and replaces this process, so signals, the exit
    code and ``--ros-args ...`` behave as with ``ros2 run``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) < 2 or argv[0] in ('-h', '--help'):
        helped = bool(argv) and argv[0] in ('-h', '--help')
        print(_run_usage(), file=sys.stdout if helped else sys.stderr)
        return 0 if helped else 2
    try:
        path = find_executable(argv[0], argv[1])
    except LaunchError as exc:
        print(f'run: {exc}', file=sys.stderr)
        return 1
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(path, [path] + argv[2:])
    return 127   # not reached


def params_file_for(spec: NodeSpec, directory: Path) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f'{spec.fq_name.strip("/").replace("/", "__")}.params.yaml'
    sections = {n.fq_name: {'ros__parameters': n.parameters} for n in (spec.nodes or [spec])}
    with open(path, 'w') as fh:
        yaml.safe_dump(sections, fh, sort_keys=True)
    return path


def command_for(spec: NodeSpec, params_dir: Path) -> list[str]:
    if spec.nodes:   # a composed process: node-specific namespace remaps, one params file
        cmd = [find_executable(spec.package, spec.executable), '--ros-args']
        for n in spec.nodes:
            cmd += ['-r', f'{n.name}:__ns:={n.namespace or "/"}']
        return cmd + ['--params-file', str(params_file_for(spec, params_dir))]
    cmd = [find_executable(spec.package, spec.executable), '--ros-args', '-r', f'__node:={spec.name}']
    if spec.namespace:
        cmd += ['-r', f'__ns:={spec.namespace}']
    if spec.parameters:
        cmd += ['--params-file', str(params_file_for(spec, params_dir))]
    for src, dst in spec.remappings:
        cmd += ['-r', f'{src}:={dst}']
    return cmd


class NodeProcess:
    """One started process of the graph: its spec, ``Popen``, log, and its side of the
    start-up handshake (:class:`free_common.node_main.ReadyPipe`): :attr:`ready` is None
    until the process wrote ``up`` (True) or closed the pipe without it (False: it exited
    during start-up)."""

    def __init__(self, spec: NodeSpec, popen: subprocess.Popen, log_path: Path, ready_fd: int = -1,
                 go_fd: int = -1):
        self.spec = spec
        self.popen = popen
        self.log_path = log_path
        self.ready_fd = ready_fd
        self.ready: bool | None = None if ready_fd >= 0 else True
        self.go_fd = go_fd    # armed start: write end of the go pipe until go() or call_off()

    def go(self, start: bool = True) -> None:
        """Armed start: let the process join the graph (``start``) or exit unstarted."""
        if self.go_fd < 0:
            return
        fd, self.go_fd = self.go_fd, -1
        try:
            if start:
                os.write(fd, b'go\n')
        except OSError:   # already gone: its death shows in the handshake
            pass
        finally:
            os.close(fd)

    def read_ready(self) -> None:
        """Take what the process wrote on its start-up pipe (call when it is readable)."""
        if self.ready_fd < 0:
            return
        try:
            got = os.read(self.ready_fd, 64)
        except BlockingIOError:
            return
        except OSError:
            got = b''
        self.ready = got.startswith(b'up')
        self.close_ready()
        if not self.ready:
            # the pipe closes as the process exits: reap it, so that dead_required() and the
            # caller's report see the death the moment the handshake failed
            try:
                self.popen.wait(2.0)
            except subprocess.TimeoutExpired:
                pass

    def close_ready(self) -> None:
        if self.ready_fd >= 0:
            os.close(self.ready_fd)
            self.ready_fd = -1

    def tail(self, n: int = 15) -> str:
        try:
            return ''.join(self.log_path.read_text(errors='replace').splitlines(keepends=True)[-n:])
        except OSError:
            return ''


class GraphRunner:
    """Start, watch and stop a graph of node processes.  Use as a context manager."""

    def __init__(self, specs: list[NodeSpec], log_dir: Path, env: dict | None = None, echo: bool = False):
        self.specs = specs
        self.log_dir = Path(log_dir)
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault('PYTHONUNBUFFERED', '1')
        self.env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        dds.apply(self.env)   # 100 ms heartbeats: acknowledgements in ms, not up to 3 s
        self.echo = echo
        self.procs: list[NodeProcess] = []

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    def start(self, armed: bool = False):
        """Start every process.  ``armed``: each imports its code, then waits for :meth:`go`
        before it joins the domain (:func:`free_common.node_main.wait_for_go`) — the front end
        runs its check for another bench meanwhile; :meth:`call_off` (or :meth:`stop`) instead
        lets them exit without having been on the domain."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        cmds = [(s, command_for(s, self.log_dir / 'params')) for s in self.specs]  # fail before starting any
        for spec, cmd in cmds:
            log_path = self.log_dir / f'{spec.fq_name.strip("/").replace("/", "__")}.log'
            out = None if self.echo else open(log_path, 'wb')
            env = dict(self.env, **spec.env)
            # the node stops when this process dies (free_common.node_main.ParentWatch:
            # PR_SET_PDEATHSIG on the forking thread + a parent-pid watch)
            env['FREE_PARENT_PID'] = str(os.getpid())
            # start-up handshake: the node writes "up" here once configured (wait_ready)
            ready_r, ready_w = os.pipe()
            os.set_blocking(ready_r, False)
            env[READY_ENV] = str(ready_w)
            go_r = go_w = -1
            if armed:
                go_r, go_w = os.pipe()
                env[GO_ENV] = str(go_r)
            # own session: a terminal's Ctrl-C / hang-up reaches only the launcher, which stops
            # the graph in order; PDEATHSIG from the fork on (also while the node imports)
            try:
                popen = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT if out else None,
                                         stdin=subprocess.DEVNULL, env=env, start_new_session=True,
                                         preexec_fn=_child_setup,
                                         pass_fds=(ready_w,) + ((go_r,) if armed else ()))
            except BaseException:
                os.close(ready_r)
                if armed:
                    os.close(go_w)
                raise
            finally:
                os.close(ready_w)   # the child's copies only: its exit closes the pipes
                if armed:
                    os.close(go_r)
                if out:
                    out.close()
            self.procs.append(NodeProcess(spec, popen, log_path, ready_r, go_w))

    def go(self):
        """Armed start: every process may now join the domain."""
        for p in self.procs:
            p.go()

    def call_off(self, timeout: float = 5.0) -> None:
        """Armed start, not to be: the processes exit without joining the domain."""
        for p in self.procs:
            p.go(start=False)
        for p in self.procs:
            try:
                p.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                p.popen.kill()
                p.popen.wait()

    # s from the start for every process to say "up" (imported, constructed, configured): the
    # device checks' own timeout (--startup-timeout) counts from then — on a loaded machine
    # the imports alone have taken 40 s, which says nothing about a driver's device
    START_TIMEOUT = 60.0

    def wait_ready(self, timeout: float, should_stop=None, idle=None) -> list[NodeProcess]:
        """Wait until every process said ``up`` (configured: constructed, overrides checked)
        or exited, at most ``timeout`` s; ``should_stop()`` true ends the wait early (it is
        checked after each event, e.g. a required node exited).  ``idle(seconds)``, if given,
        is called between checks instead of sleeping (a front end spins its own node).
        Returns the processes still starting (neither up nor exited)."""
        end = time.monotonic() + timeout
        while True:
            pending = [p for p in self.procs if p.ready is None]
            if pending and idle is None:
                readable, _, _ = select.select([p.ready_fd for p in pending], [], [],
                                               max(0.0, min(0.1, end - time.monotonic())))
            else:
                readable = [p.ready_fd for p in pending]   # non-blocking reads: cheap to try
            for p in pending:
                if p.ready_fd in readable:
                    p.read_ready()
            pending = [p for p in self.procs if p.ready is None]
            if not pending or (should_stop is not None and should_stop()) or time.monotonic() >= end:
                return pending
            if idle is not None:
                idle(min(0.05, max(0.0, end - time.monotonic())))

    def process(self, name: str) -> NodeProcess:
        for p in self.procs:
            if p.spec.name == name or p.spec.fq_name == name:
                return p
        raise KeyError(name)

    def dead_required(self) -> NodeProcess | None:
        for p in self.procs:
            if p.spec.required and p.popen.poll() is not None:
                return p
        return None

    # head start of each stop stage (s): the next group gets its SIGINT when this one has
    # exited or after this long — by then the commanders' loops have stopped (no new
    # commands), and the recorder's drain still takes everything the others flush
    STAGE_GAPS = (0.5, 0.5)
    # s from the stop's request (the front end's signal, else the first SIGINT): whatever is
    # still running then gets SIGKILL, so no node outlives the request by more than this (the
    # guarantee: no process of the graph survives 5 s).  Within it: the stages (1 s), a node's
    # flush (free_common.node_main.FLUSH_TIMEOUT, 2.5 s) and the recorder's drain (drain_max,
    # 2.5 s) from its own SIGINT, then the bag's close.
    STOP_DEADLINE = 4.6
    # s: the least an ordered stop gets, however late the front end got to it (the stages and a
    # recorder's drain of what the commanders flushed)
    STOP_FLOOR = 2.0

    def stop(self, deadline: float | None = None, since: float | None = None) -> dict:
        """Stop the graph; returns {fq_name: returncode}.

        In order: the commanders (:data:`STOP_FIRST`), then every other node (drivers vent),
        then the recorders (:data:`STOP_LAST`), which record until the others are gone
        (their drain waits for quiet).  Each stage gets SIGINT once the previous one has
        exited, or after its head start (:attr:`STAGE_GAPS`); whatever is left
        ``deadline`` s (:attr:`STOP_DEADLINE`) after the first SIGINT (or ``since``) gets SIGKILL (a node
        ignores a second SIGINT/SIGTERM while it shuts down).  ``since``: when the stop was
        asked for (``time.monotonic()``, e.g. the front end's signal), if before now — the
        deadline counts from then, so the guarantee holds from the operator's signal, not from
        whenever the front end got to its first SIGINT.  Front-end signals arriving meanwhile
        are ignored, so the stop always completes.
        """
        def key(p):
            return (p.spec.package, p.spec.executable)
        first = [p for p in self.procs if key(p) in STOP_FIRST]
        middle = [p for p in self.procs if key(p) not in STOP_FIRST | STOP_LAST]
        last = [p for p in self.procs if key(p) in STOP_LAST]
        now = time.monotonic()
        end = min(now, now if since is None else since) + (self.STOP_DEADLINE if deadline is None else deadline)
        end = max(end, now + self.STOP_FLOOR)   # a front end that got to it late: still an ordered stop
        unstarted = [p for p in self.procs if p.go_fd >= 0]   # armed, never given go: they exit on EOF
        for p in self.procs:   # the handshake is over either way
            p.close_ready()
            p.go(start=False)
        for p in unstarted:
            try:
                p.popen.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        with _Shielded():
            signalled = []
            for group, gap in zip((first, middle, last), self.STAGE_GAPS + (0.0,)):
                alive = [p for p in group if p.popen.poll() is None]
                self._signal(alive, signal.SIGINT)
                signalled += alive
                self._wait(alive, gap)
            alive = [p for p in signalled if p.popen.poll() is None]
            self._wait(alive, end - time.monotonic())
            alive = [p for p in alive if p.popen.poll() is None]
            if alive:
                _say('stop: ' + ', '.join(p.spec.fq_name for p in alive) + ' still running '
                     f'{self.STOP_DEADLINE if deadline is None else deadline:g} s after the stop: killed')
                self._signal(alive, signal.SIGKILL)
                self._wait(alive, 2.0)
        return {p.spec.fq_name: p.popen.returncode for p in self.procs}

    @staticmethod
    def _signal(procs, sig):
        for p in procs:
            try:
                p.popen.send_signal(sig)
            except ProcessLookupError:
                pass

    @staticmethod
    def _wait(procs, seconds: float):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and any(p.popen.poll() is None for p in procs):
            time.sleep(0.02)


# ---------------------------------------------------------------------- config
def default_run_dir(graph: str, base: str | os.PathLike | None = None) -> Path:
    """A fresh run directory ``<base>/<graph>-<time>`` (absolute, created exclusively: two
    launches in the same second get ``…-2``, ``…-3``) — the default of ``./free launch`` and of
    the ``launch/*.launch.py`` files (``out:=`` unset)."""
    base = Path(base) if base is not None else runs_base()
    return unique_run_dir(base / f'{graph}-{_dt.datetime.now():%Y%m%d-%H%M%S}').resolve()


def plan(graph: str, config: str | None = None, sets: list[str] | None = None, out: str | os.PathLike | None = None,
         record: bool = True, net=None,
         params: tuple[str, str] | None = None) -> tuple[dict, Path, list[NodeSpec]]:
    """The graph config, run directory and node specs of one launch — the single planner of
    both front ends (``./free launch`` and ``ros2 launch free_bringup <graph>.launch.py``).
    ``params``: a checked ``--params`` (path, set), applied before the ``--set`` overrides.

    The network reach (``net``: the ``--peers``/``--network``/``--domain`` flags, else the
    config's ``network:`` section, else the environment; :mod:`free_common.network`) is
    written into ``os.environ`` here, before rclpy starts, and printed in one line; beyond
    localhost the controller's link safety is armed (:func:`~free_bringup.graph.config.arm_link_guard`)."""
    cfg = apply_overrides(apply_params(load_config(config, graph), params), sets or [])
    reach = network.resolve(getattr(net, 'peers', None), getattr(net, 'network', None),
                            getattr(net, 'domain', None), cfg.get('network'))
    network.apply(reach)
    armed = arm_link_guard(cfg, reach) if graph != 'module' else ''
    print(reach.describe() + (f'; {armed}' if armed else ''), flush=True)
    run_dir = Path(out).resolve() if out else default_run_dir(graph)
    if not record:
        cfg['record'] = False
    elif cfg.get('record', True):
        cfg.setdefault('recorder', {}).setdefault('bag_path', str(run_dir / 'bag'))
    return cfg, run_dir, GRAPHS[graph](cfg)


def apply_params(cfg: dict, params: tuple[str, str] | None) -> dict:
    """``--params PATH[:SET]`` (checked: :func:`free_sim.params_file.resolve_params_spec`):
    every node of the config that models the FREE — simulator, controller (feed-forward,
    direction), the stand-in IMU's emulator — gets the file and the set."""
    if params is None:
        return cfg
    path, name = params
    for node in ('simulator', 'controller'):
        if isinstance(cfg.get(node), dict):
            cfg[node].update(params_file=path, params_set=name)
    emu = (cfg.get('imu') or {}).get('emulator')
    if isinstance(emu, dict) and emu.get('motion', 'free_model') == 'free_model':
        emu.update(params_file=path, params_set=name)
    return cfg


def run_until_stopped(runner: GraphRunner, failure_grace: float = 3.0,
                      signals: FrontEndSignals | None = None) -> int:
    """Watch the graph until SIGINT/SIGTERM/SIGHUP (exit 0) or a required node dies (exit 1).

    After a death the other nodes keep running for ``failure_grace`` s (a signal ends
    that early), so their watchdogs act and the recorder records it; then all stop.
    ``signals``: the caller's :class:`FrontEndSignals` (else installed here).
    """
    own = signals is None
    sigs = FrontEndSignals() if own else signals
    if own:
        sigs.__enter__()
    sigs.raising = False
    try:
        while sigs.signum is None:
            dead = runner.dead_required()
            if dead is not None:
                print(describe_death(dead), file=sys.stderr, flush=True)
                end = time.monotonic() + max(0.0, failure_grace)
                if failure_grace > 0:
                    print(f'stopping the graph in {failure_grace:g} s', file=sys.stderr, flush=True)
                while sigs.signum is None and time.monotonic() < end:
                    time.sleep(0.05)
                runner.stop(since=sigs.at)
                return 1
            time.sleep(0.1)
        _say(f'{signal.Signals(sigs.signum).name}: stopping the graph')
        runner.stop(since=sigs.at)
        return 0
    finally:
        if own:
            sigs.__exit__()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free launch', description=__doc__.split('\n\n')[0])
    ap.add_argument('graph', choices=sorted(GRAPHS))
    ap.add_argument('--config', help='graph YAML file or shipped config name, e.g. rig_simulated '
                    '(default: sim.yaml for sim, rig_bucknell.yaml = real hardware for rig/module)')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE')
    ap.add_argument('--params', metavar='PATH.yaml[:SET]',
                    help="FREE parameter file (free_params.yaml schema): the simulated FREE and the "
                         "controller's model (docs/experiments.md)")
    ap.add_argument('--out', help='run directory (default runs/<graph>-<time>)')
    ap.add_argument('--no-record', action='store_true')
    ap.add_argument('--paused', action='store_true',
                    help='sim: wait for sim/run (std_msgs/Bool, transient local) before the first step')
    ap.add_argument('--echo', action='store_true', help='node output to this terminal instead of log files')
    ap.add_argument('--failure-grace', type=float, default=3.0, metavar='S',
                    help='after a required node dies, keep the rest running this long (s) before '
                         'stopping them (default 3: watchdogs act, and a lagging recorder catches up '
                         'before the publishers exit and take their unacknowledged samples with them)')
    ap.add_argument('--startup-timeout', type=float, default=15.0, metavar='S',
                    help='drivers must be up this long after their processes started (imported and '
                         'configured, within %g s): managed nodes active, IMU drivers streaming '
                         '(default 15)' % GraphRunner.START_TIMEOUT)
    ap.add_argument('--allow-degraded', action='store_true',
                    help='keep the graph running (and say so) when a driver did not come up')
    ap.add_argument('--console', action='store_true',
                    help='also start the bench console (/console, http://127.0.0.1:8080; its parameters '
                         'with --set console.port=8081 etc., see docs/console.md); it stops with the graph')
    network.add_arguments(ap)
    a = ap.parse_args(argv)
    with FrontEndSignals(raising=True) as sigs:
        try:
            return _launch(a, sigs)
        except Interrupted as exc:
            _say(f'launch: {exc}: stopped')
            return 128 + exc.signum


def _launch(a, sigs: FrontEndSignals) -> int:
    from free_bringup.graph.liveness import GraphProbe, check_came_up, find_other_bench
    runner = None
    probe = None
    try:
        try:
            sets = list(a.set) + (['paused=true'] if a.paused else [])
            params = None
            if a.params:   # checked before anything starts; --set still wins
                from free_sim.params_file import resolve_params_spec
                params = resolve_params_spec(a.params)
            cfg, out, specs = plan(a.graph, a.config, sets, a.out, record=not a.no_record, net=a,
                                   params=params)
            if a.console:
                specs = specs + [console_spec(cfg.get('console'), out.parent)]
            preflight(out, cfg)
            # armed: the processes import while this front end looks for another bench
            runner = GraphRunner(specs, out / 'logs', echo=a.echo)
            runner.start(armed=True)
            probe = GraphProbe()
            other = find_other_bench(probe.node, specs, spin=probe.spin)
            if other:
                runner.call_off()
                runner = None
                raise LaunchError(other)
            runner.go()
        except (LaunchError, RunDirError, OSError, yaml.YAMLError, ValueError) as exc:   # NetworkError too
            print(f'launch: {exc}', file=sys.stderr)
            return 2
        problems = check_came_up(probe, runner, a.startup_timeout)
        dead = runner.dead_required()
        # from here on a signal is the ordinary stop (exit 0), also one that comes the moment
        # "graph running" is out, while the probe is still being closed
        sigs.raising = False
        if dead is None and problems:
            for msg in problems:
                _say(f'launch: {msg}')
            if not a.allow_degraded:
                _say(f'launch: {a.graph} graph did not come up; stopping it (--allow-degraded keeps it running)')
                runner.stop()
                return 1
            print(f'{a.graph} graph running DEGRADED ({len(problems)} driver(s) not up, see above), '
                  f'logs in {out / "logs"}; Ctrl-C to stop', flush=True)
        elif dead is None:
            print(f'{a.graph} graph running ({len(specs)} nodes), logs in {out / "logs"}; Ctrl-C to stop',
                  flush=True)
        probe.close()
        probe = None
        return run_until_stopped(runner, a.failure_grace, sigs)
    finally:
        if runner is not None:
            runner.stop(since=sigs.at)   # no-op when already stopped; after an Interrupted: the ordered stop
        if probe is not None:
            probe.close()


if __name__ == '__main__':
    sys.exit(main())
