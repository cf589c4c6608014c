"""Process launcher for bench graphs (for labs without ``launch_ros``).

Starts every :class:`~free_bringup.graph.spec.NodeSpec` as its own process, finding the
executable through the ament index the way ``ros2 run`` does, with its parameters in a
generated ``--params-file``.  Ctrl-C / SIGTERM stop the graph (SIGINT to every node,
then SIGTERM, then SIGKILL after a grace period); the recorder is stopped last, so the
bag holds the other nodes' final messages.  If a required node dies the launcher names
it (with the last lines of its log), lets the rest run for ``--failure-grace`` seconds
(default 1 s — longer than the drivers' command watchdogs, so the bag shows the graph
going safe: e.g. the regulator venting after a controller crash), then stops the rest
and exits non-zero.  The run directory is checked (writable, disk space) before any
node starts.

    ./free launch sim [--config FILE] [--set controller.kp=20000] [--out DIR]
"""
from __future__ import annotations

import argparse
import datetime as _dt
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from free_bringup.graph.preflight import RunDirError, preflight
from free_bringup.graph.registry import GRAPHS
from free_bringup.graph.spec import NodeSpec

# Nodes stopped only after all others have exited (package, executable).
STOP_LAST = {('free_bringup', 'recorder')}


class LaunchError(RuntimeError):
    pass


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
    def __init__(self, spec: NodeSpec, popen: subprocess.Popen, log_path: Path):
        self.spec = spec
        self.popen = popen
        self.log_path = log_path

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
        self.echo = echo
        self.procs: list[NodeProcess] = []

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    def start(self):
        self.log_dir.mkdir(parents=True, exist_ok=True)
        cmds = [(s, command_for(s, self.log_dir / 'params')) for s in self.specs]  # fail before starting any
        for spec, cmd in cmds:
            log_path = self.log_dir / f'{spec.fq_name.strip("/").replace("/", "__")}.log'
            out = None if self.echo else open(log_path, 'wb')
            env = dict(self.env, **spec.env)
            popen = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT if out else None,
                                     stdin=subprocess.DEVNULL, env=env, start_new_session=True)
            if out:
                out.close()
            self.procs.append(NodeProcess(spec, popen, log_path))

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

    def stop(self, grace: float = 5.0) -> dict:
        """Stop the graph; returns {fq_name: returncode}.

        SIGINT, then SIGTERM, then SIGKILL; first every node except the recorders
        (:data:`STOP_LAST`), then the recorders, which record until the others are gone.
        """
        first = [p for p in self.procs if (p.spec.package, p.spec.executable) not in STOP_LAST]
        last = [p for p in self.procs if (p.spec.package, p.spec.executable) in STOP_LAST]
        for group in (first, last):
            self._stop_group(group, grace)
        return {p.spec.fq_name: p.popen.returncode for p in self.procs}

    @staticmethod
    def _stop_group(procs, grace: float):
        alive = [p for p in procs if p.popen.poll() is None]
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            for p in alive:
                try:
                    p.popen.send_signal(sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline and any(p.popen.poll() is None for p in alive):
                time.sleep(0.02)
            alive = [p for p in alive if p.popen.poll() is None]
            if not alive:
                break


def describe_death(p: NodeProcess) -> str:
    rc = p.popen.returncode
    how = f'killed by signal {signal.Signals(-rc).name}' if rc is not None and rc < 0 else f'exit code {rc}'
    tail = p.tail()
    return f'node {p.spec.fq_name} ({p.spec.package}/{p.spec.executable}) died: {how}' + (
        f'\n--- last lines of {p.log_path} ---\n{tail}' if tail else '')


# ---------------------------------------------------------------------- config
# Default config per graph.  ``rig`` and ``module`` default to the real Bucknell hardware:
# the stand-ins (simulated DAQ, emulated IMU) are only ever used when asked for by name
# (``--config rig_simulated``), never as a silent default.
DEFAULT_CONFIGS = {'sim': 'sim.yaml', 'rig': 'rig_bucknell.yaml', 'module': 'rig_bucknell.yaml'}


def config_dir() -> str:
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory('free_bringup'), 'config')


def resolve_config(path: str | None, graph: str) -> str:
    """Path of a graph config: ``path`` if it is a file, else the shipped config of that
    name (``rig_simulated`` or ``rig_simulated.yaml``), else the graph's default."""
    if path is None:
        return os.path.join(config_dir(), DEFAULT_CONFIGS.get(graph, f'{graph}.yaml'))
    if os.path.exists(path) or os.sep in path:
        return path
    name = path if path.endswith(('.yaml', '.yml')) else f'{path}.yaml'
    shipped = os.path.join(config_dir(), name)
    if os.path.exists(shipped):
        return shipped
    avail = sorted(f[:-5] for f in os.listdir(config_dir()) if f.endswith('.yaml'))
    raise LaunchError(f'config {path!r}: no such file, and no shipped config of that name '
                      f'(shipped: {", ".join(avail)})')


def load_config(path: str | None, graph: str) -> dict:
    """Graph config: ``path`` (a file or a shipped config name), else the graph's default
    (:data:`DEFAULT_CONFIGS`)."""
    path = resolve_config(path, graph)
    with open(path) as fh:
        cfg = yaml.safe_load(fh) or {}
    if not isinstance(cfg, dict):
        raise LaunchError(f'{path}: expected a mapping')
    return cfg


def apply_overrides(cfg: dict, sets: list[str]) -> dict:
    """``node.param=value`` (a node's parameter) or ``key=value`` (a graph setting such as
    ``clock_mode``) overrides; values are parsed as YAML (1e4, true, [0,0,1], text)."""
    for item in sets or []:
        key, sep, value = item.partition('=')
        if not sep or not key:
            raise LaunchError(f'--set expects node.param=value or key=value, got {item!r}')
        if '.' not in key:
            if isinstance(cfg.get(key), dict):
                raise LaunchError(f'--set {item!r}: {key} is a node section; use {key}.param=value')
            cfg[key] = yaml.safe_load(value)
            continue
        node, param = key.split('.', 1)
        cfg.setdefault(node, {})
        if not isinstance(cfg[node], dict):
            raise LaunchError(f'--set {item!r}: {node} is not a node section')
        cfg[node][param] = yaml.safe_load(value)
    return cfg


def run_until_stopped(runner: GraphRunner, failure_grace: float = 3.0) -> int:
    """Watch the graph until SIGINT/SIGTERM (exit 0) or a required node dies (exit 1).

    After a death the other nodes keep running for ``failure_grace`` s (a signal ends
    that early), so their watchdogs act and the recorder records it; then all stop.
    """
    stop = {'sig': None}

    def _handler(signum, frame):
        stop['sig'] = signum
    old = {s: signal.signal(s, _handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while stop['sig'] is None:
            dead = runner.dead_required()
            if dead is not None:
                print(describe_death(dead), file=sys.stderr, flush=True)
                end = time.monotonic() + max(0.0, failure_grace)
                if failure_grace > 0:
                    print(f'stopping the graph in {failure_grace:g} s', file=sys.stderr, flush=True)
                while stop['sig'] is None and time.monotonic() < end:
                    time.sleep(0.05)
                runner.stop()
                return 1
            time.sleep(0.1)
        runner.stop()
        return 0
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free launch', description=__doc__.split('\n\n')[0])
    ap.add_argument('graph', choices=sorted(GRAPHS))
    ap.add_argument('--config', help='graph YAML file or shipped config name, e.g. rig_simulated '
                    '(default: sim.yaml for sim, rig_bucknell.yaml = real hardware for rig/module)')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE')
    ap.add_argument('--out', help='run directory (default runs/<graph>-<time>)')
    ap.add_argument('--no-record', action='store_true')
    ap.add_argument('--echo', action='store_true', help='node output to this terminal instead of log files')
    ap.add_argument('--failure-grace', type=float, default=3.0, metavar='S',
                    help='after a required node dies, keep the rest running this long (s) before '
                         'stopping them (default 3: watchdogs act, and a lagging recorder catches up '
                         'before the publishers exit and take their unacknowledged samples with them)')
    a = ap.parse_args(argv)
    try:
        cfg = apply_overrides(load_config(a.config, a.graph), a.set)
        out = Path(a.out or Path('runs') / f'{a.graph}-{_dt.datetime.now():%Y%m%d-%H%M%S}').resolve()
        if a.no_record:
            cfg['record'] = False
        else:
            cfg.setdefault('recorder', {}).setdefault('bag_path', str(out / 'bag'))
        specs = GRAPHS[a.graph](cfg)
        preflight(out, cfg)
        runner = GraphRunner(specs, out / 'logs', echo=a.echo)
        runner.start()
    except (LaunchError, RunDirError, OSError, yaml.YAMLError, ValueError) as exc:
        print(f'launch: {exc}', file=sys.stderr)
        return 2
    print(f'{a.graph} graph running ({len(specs)} nodes), logs in {out / "logs"}; Ctrl-C to stop', flush=True)
    return run_until_stopped(runner, a.failure_grace)


if __name__ == '__main__':
    sys.exit(main())
