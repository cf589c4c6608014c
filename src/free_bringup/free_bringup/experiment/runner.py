"""``./free experiment NAME``: run a named experiment through the real node graph.

1. start simulator (or rig drivers), controller and recorder as separate processes;
2. wait until the graph is wired (every expected subscription matched);
3. send the experiment's timed commands (latched ``rotation_trajectory`` messages,
   acknowledged by the controller and the recorder) and start the simulator;
4. wait for the end of the experiment (sim time in lockstep, wall time in realtime),
   watching that no node dies; stop the graph (the recorder closes the bag);
5. derive ``metrics.json`` and ``plot.png`` from the bag alone (``free_bringup.report``)
   and print the run directory and a short table.

Open-loop experiments (kind ``sweep``: the static pressure sweep of thesis Sec. 6.1) run
the graph's open-loop variant (``graphs.OPEN_LOOP_GRAPHS``: free_control's
``pressure_schedule`` node instead of the controller); step 3 sends the pressure program
(latched ``pressure_schedule``), and the report is the per-level sweep statistics and the
Figs. 6.1-6.5-style plot.  ``--set sweep.p_max_psi=4`` etc. change the sweep itself.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import sys
import time
from pathlib import Path

import yaml

from free_bringup import graphs
from free_bringup.diskcheck import RunDirError, preflight
from free_bringup.launcher import GraphRunner, LaunchError, apply_overrides, describe_death, load_config
from free_bringup.schedule import Experiment, from_config
from free_common import contract
from free_common.units import PSI


class ExperimentError(RuntimeError):
    pass


def load_experiments(path: str | None = None) -> dict:
    if path is None:
        from ament_index_python.packages import get_package_share_directory
        path = os.path.join(get_package_share_directory('free_bringup'), 'config', 'experiments.yaml')
    with open(path) as fh:
        return yaml.safe_load(fh) or {}


def resolve(name: str, table: dict) -> tuple[str, dict]:
    key = name.replace('.', '_').replace('-', '_')
    for exp_name, entry in table.items():
        if name == exp_name or key == exp_name or name in entry.get('aliases', []):
            return exp_name, entry
    raise ExperimentError(f'unknown experiment {name!r}; available: ' + ', '.join(
        f'{n} ({"/".join(e.get("aliases", []))})' for n, e in table.items()))


def build_config(exp: Experiment, args) -> dict:
    """Graph config for ``exp``: the graph's YAML, the experiment's gains / parameter set /
    rate, then ``--set`` overrides.

    ``sim``: the simulator is the plant (parameter set, duration, stand-in profiles).
    ``rig``: wall clock only; the controller runs on its own timer at ``rate``; the plant is
    the FREE on the bench — or, with a stand-in config (``rig_simulated``), the emulated
    IMU's FREE model, which then gets the experiment's parameter set too.
    """
    if args.graph not in ('sim', 'rig'):
        raise ExperimentError(f'experiments close the loop with the controller: use --graph sim or rig '
                              f'(the {args.graph!r} graph has none; use ./free launch {args.graph})')
    sim = args.graph == 'sim'
    if exp.open_loop and args.graph not in graphs.OPEN_LOOP_GRAPHS:
        raise ExperimentError(f'{exp.kind} experiments run open loop (no controller); the {args.graph!r} '
                              f'graph has no open-loop variant yet (available: '
                              f'{", ".join(sorted(graphs.OPEN_LOOP_GRAPHS))})')
    if not sim:
        if args.clock == 'lockstep':
            raise ExperimentError('lockstep needs the simulator: use --clock realtime with --graph rig')
        if args.imu_profile or args.regulator:
            raise ExperimentError('--imu-profile/--regulator choose simulator stand-ins; on the rig graph the '
                                  'devices come from the config (--config rig_simulated for the stand-ins)')
    cfg = load_config(args.config, args.graph)
    cfg['clock_mode'] = args.clock
    cfg.setdefault('controller', {})
    cfg['controller'].update(exp.controller)
    cfg['controller']['params_set'] = exp.params_set
    if sim:
        cfg.setdefault('simulator', {})
        cfg['simulator']['params_set'] = exp.params_set
        # lockstep: stop at the end; realtime: the simulator runs from its own start, before the
        # wiring wait and the commands' start (now + 1 s), so a duration counted from there cut
        # runs short on a loaded machine — it runs until the graph is stopped instead
        cfg['simulator']['duration'] = exp.duration if args.clock == 'lockstep' else 0.0
        if args.imu_profile:
            cfg['simulator']['imu_profile'] = args.imu_profile
        if args.regulator:
            cfg['simulator']['regulator_profile'] = args.regulator
    else:
        cfg['use_sim_time'] = False
        cfg['controller']['use_sim_time'] = False
        cfg['controller']['trigger'] = 'timer'
        emu = (cfg.get('imu') or {}).get('emulator')
        if isinstance(emu, dict) and emu.get('motion', 'free_model') == 'free_model':
            emu['params_set'] = exp.params_set      # the stand-in FREE is the experiment's FREE
    rate = args.rate or exp.rate
    if rate:
        cfg['controller']['rate'] = rate
        if sim:
            cfg['simulator']['step_rate'] = rate
            cfg['simulator']['imu_rate'] = rate
    if exp.open_loop:
        _open_loop_config(exp, cfg, rate)
    cfg = apply_overrides(cfg, args.set)
    return cfg


def _open_loop_config(exp: Experiment, cfg: dict, rate: float | None) -> None:
    """An open-loop experiment's graph config: ``pressure_schedule`` instead of ``controller``.

    On the simulated FREE a sweep above the parameter set's critical pressure is refused:
    the lumped model has no static equilibrium there (fibres unwind, Eq. 2.2; ~7.0 psi for
    thesis_sec6_2_40deg), the simulator would vent like a burst FREE and the statistics
    would be meaningless.
    """
    cfg.pop('controller', None)
    cmd = cfg.setdefault('pressure_schedule', {})
    cmd.setdefault('p_max', 10.0 * PSI)
    if rate:
        cmd['rate'] = rate
    sweep_top = float(exp.sweep.get('p_max_pa', 0.0))
    if sweep_top > float(cmd['p_max']):
        raise ExperimentError(f'sweep p_max {sweep_top:.0f} Pa is above the command clamp '
                              f'pressure_schedule.p_max = {float(cmd["p_max"]):.0f} Pa')
    if 'simulator' in cfg:
        from free_sim.model import critical_pressure, load_parameter_set, static_equilibrium
        fp = load_parameter_set(exp.params_set, cfg['simulator'].get('params_file') or None)
        try:
            static_equilibrium(fp, sweep_top)
        except RuntimeError:
            p_crit = critical_pressure(fp, p_max=sweep_top)
            raise ExperimentError(
                f'sweep p_max {sweep_top / PSI:.2f} psi: the simulated FREE ({exp.params_set}) has no static '
                f'equilibrium above {p_crit / PSI:.2f} psi (the fibres unwind, Eq. 2.2); '
                f'choose e.g. --set sweep.p_max_psi={0.85 * p_crit / PSI:.1f}') from None


def experiment_overrides(name: str, entry: dict, sets: list[str]) -> tuple[dict, list[str]]:
    """Split ``--set`` items: ``sweep.KEY=VALUE`` change a sweep experiment's settings
    (``p_max_psi``, ``n_steps``, ``hold``, ``repeats``, ``settle_fraction``); the rest are
    graph/node overrides.  Returns (updated copy of the entry, remaining items)."""
    from free_bringup.schedule import SWEEP_KEYS
    entry, rest = dict(entry), []
    for item in sets or []:
        key, sep, value = item.partition('=')
        if not key.startswith('sweep.'):
            rest.append(item)
            continue
        sub = key[len('sweep.'):]
        if entry.get('kind') != 'sweep':
            raise ExperimentError(f'--set {item!r}: {name} is not a sweep experiment')
        if not sep or sub not in SWEEP_KEYS:
            raise ExperimentError(f'--set {item!r}: expected sweep.KEY=VALUE with KEY one of '
                                  f'{", ".join(SWEEP_KEYS)}')
        entry[sub] = yaml.safe_load(value)
        entry.pop('duration', None)      # follows the new schedule
    return entry, rest


class Orchestrator:
    """In-process rclpy node that wires, starts and watches an experiment."""

    def __init__(self, namespace: str, lockstep: bool, open_loop: bool = False):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Bool
        from trajectory_msgs.msg import JointTrajectory
        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node('experiment', namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        latched = contract.SCHEDULE_QOS
        self.pub_traj = self.node.create_publisher(JointTrajectory, 'rotation_trajectory', latched)
        # open loop: the pressure program for free_control's pressure_schedule node
        self.pub_schedule = self.node.create_publisher(JointTrajectory, 'pressure_schedule', latched) \
            if open_loop else None
        self.pub_run = self.node.create_publisher(Bool, 'sim/run', contract.COMMAND_LATCHED_QOS)
        self.sim_time = None
        self.last_clock_wall = time.monotonic()
        self.driver_error = None
        if lockstep:
            self.node.create_subscription(Clock, '/clock', self._on_clock, 10)

    def watch_drivers(self, status_names: list[str]):
        """Fail the run when one of these diagnostics statuses (a driver's own status, e.g.
        ``/regulator: driver``) reports ERROR — e.g. its DAQ did not open at configure."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        names = set(status_names)
        if not names:
            return

        def _on_diag(arr):
            for st in arr.status:
                if st.name in names and st.level == DiagnosticStatus.ERROR and self.driver_error is None:
                    self.driver_error = f'{st.name}: {st.message}'
        self.node.create_subscription(DiagnosticArray, '/diagnostics', _on_diag,
                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))

    def check(self, runner: GraphRunner):
        """Raise if a required node died or a watched driver reported an error."""
        dead = runner.dead_required()
        if dead is not None:
            raise ExperimentError(describe_death(dead))
        if self.driver_error is not None:
            fq_name = self.driver_error.split(':', 1)[0]
            procs = [p for p in runner.procs if p.spec.fq_name == fq_name]
            tail = procs[0].tail(3) if procs else ''
            raise ExperimentError(f'driver error: {self.driver_error}' + (
                f'\n--- last lines of {procs[0].log_path} ---\n{tail}' if tail else
                f' (node logs in {runner.log_dir})'))

    def _on_clock(self, msg):
        self.sim_time = msg.clock.sec + msg.clock.nanosec * 1e-9
        self.last_clock_wall = time.monotonic()

    def watch_recorder(self, recorder_fq_name: str):
        from std_msgs.msg import UInt64
        self.recorder_count = None
        self.recorder_changed = time.monotonic()

        def _on(msg):
            if msg.data != self.recorder_count:
                self.recorder_count = msg.data
                self.recorder_changed = time.monotonic()
        self.node.create_subscription(UInt64, f'{recorder_fq_name}/received', _on, 10)

    def wait_recorder_quiet(self, quiet: float, timeout: float):
        """Spin until the recorder's message count has not changed for ``quiet`` s."""
        if not hasattr(self, 'recorder_count'):
            self.spin(1.0)
            return
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.spin(0.05)
            if self.recorder_count is not None and time.monotonic() - self.recorder_changed >= quiet:
                return

    def spin(self, seconds: float):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.02, max(0.0, end - time.monotonic())))

    def wait_wired(self, expected: list[tuple[str, str]], runner: GraphRunner, timeout: float):
        """Wait until each (topic, node name) subscription exists."""
        deadline = time.monotonic() + timeout
        missing = expected
        while time.monotonic() < deadline:
            self.check(runner)
            missing = [(t, n) for t, n in expected
                       if n not in {i.node_name for i in self.node.get_subscriptions_info_by_topic(t)}]
            if not missing:
                return
            self.spin(0.1)
        raise ExperimentError('graph not wired after %.0f s; missing subscriptions: %s' % (
            timeout, ', '.join(f'{n} on {t}' for t, n in missing)))

    def send_commands(self, exp: Experiment, t0_ns: int):
        from builtin_interfaces.msg import Duration
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        from free_common.msgs import stamp_from_ns
        for cmd in exp.commands:
            msg = JointTrajectory()
            msg.header.stamp = stamp_from_ns(t0_ns + int(round(cmd.start * 1e9)))
            msg.joint_names = ['rotation']
            for tfs, pos in cmd.waypoints:
                pt = JointTrajectoryPoint()
                pt.positions = [float(pos)]
                pt.velocities = [0.0]
                pt.time_from_start = Duration(sec=int(tfs), nanosec=int(round((tfs % 1.0) * 1e9)))
                msg.points.append(pt)
            self.pub_traj.publish(msg)
        from rclpy.duration import Duration as RclDuration
        if not self.pub_traj.wait_for_all_acked(RclDuration(seconds=10.0)):
            raise ExperimentError('controller/recorder did not acknowledge the experiment commands')

    def send_pressure_schedule(self, exp: Experiment, t0_ns: int):
        """The open-loop program (``exp.pressure_schedule``) as one latched JointTrajectory
        (joint ``pressure``, stamp = t0, levels held from each point's time_from_start on)."""
        from builtin_interfaces.msg import Duration
        from rclpy.duration import Duration as RclDuration
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        from free_common.msgs import stamp_from_ns
        msg = JointTrajectory()
        msg.header.stamp = stamp_from_ns(t0_ns)
        msg.joint_names = ['pressure']
        for t, p in exp.pressure_schedule:
            ns = int(round(float(t) * 1e9))
            msg.points.append(JointTrajectoryPoint(
                positions=[float(p)], time_from_start=Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
        self.pub_schedule.publish(msg)
        if not self.pub_schedule.wait_for_all_acked(RclDuration(seconds=10.0)):
            raise ExperimentError('pressure_schedule/recorder did not acknowledge the pressure program')

    def wait_streaming(self, topics: list[tuple[str, type]], runner: GraphRunner, timeout: float):
        """Wait until a message arrived on each (topic, type): the devices really stream."""
        seen = set()
        subs = [self.node.create_subscription(typ, topic, lambda _m, t=topic: seen.add(t),
                                              contract.BENCH_QOS, raw=True) for topic, typ in topics]
        try:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                self.check(runner)
                if len(seen) == len(topics):
                    return
                self.spin(0.1)
            raise ExperimentError('no data after %.0f s on: %s (see the node logs in %s)' % (
                timeout, ', '.join(t for t, _ in topics if t not in seen), runner.log_dir))
        finally:
            for sub in subs:
                self.node.destroy_subscription(sub)

    def start_sim(self):
        from std_msgs.msg import Bool
        self.pub_run.publish(Bool(data=True))

    def close(self):
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def run_experiment(exp: Experiment, cfg: dict, out: Path, graph: str = 'sim', echo: bool = False,
                   stall_timeout: float = 30.0) -> Path:
    lockstep = cfg.get('clock_mode') == 'lockstep'
    ns = contract.channel_namespace(cfg.get('channel', 0))
    rate = float(cfg.get('simulator', {}).get('step_rate') or cfg.get('controller', {}).get('rate') or 500.0)
    try:  # before any node starts: a clear error, not a dead recorder after the wiring timeout
        preflight(out, cfg, expected_messages=int((exp.duration + 2.0) * rate * len(graphs.SIM_TOPICS)))
    except RunDirError as exc:
        raise ExperimentError(str(exc)) from None
    meta = exp.metadata()
    commander = 'pressure_schedule' if exp.open_loop else 'controller'   # who publishes pressure_cmd
    command_topic = f'{ns}/pressure_schedule' if exp.open_loop else f'{ns}/rotation_trajectory'
    meta.update({'graph': graph, 'clock_mode': cfg.get('clock_mode'), 'channel': int(cfg.get('channel', 0)),
                 'gains': None if exp.open_loop else {k: cfg['controller'].get(k) for k in ('kp', 'ki', 'kd')},
                 'p_max': cfg[commander].get('p_max', 10.0 * 6894.757293168),
                 'config': cfg})
    cfg.setdefault('recorder', {})
    cfg['recorder'].setdefault('bag_path', str(out / 'bag'))
    cfg['recorder']['metadata_json'] = json.dumps(meta, default=str)
    specs = (graphs.OPEN_LOOP_GRAPHS if exp.open_loop else graphs.GRAPHS)[graph](cfg)
    (out / 'run.yaml').write_text(yaml.safe_dump({'experiment': exp.name, 'metadata': meta}, sort_keys=False))
    # who takes the commands: the simulator, or the regulator driver once it is configured
    # (a driver that failed to open its DAQ never subscribes: the run stops here)
    expected = [(f'{ns}/pressure_cmd', 'simulator' if graph == 'sim' else 'regulator')]
    if not exp.open_loop or lockstep:   # the open-loop commander reads imu/data only for the stamps
        expected.append((f'{ns}/imu/data', commander))
    expected.append((command_topic, commander))
    for rec in (s for s in specs if s.name == 'recorder'):
        expected += [(t, 'recorder') for t in rec.parameters.get('topics') or []
                     if not t.endswith('rotation_setpoint')]
        if (command_topic, 'recorder') not in expected:   # rig: recorded by regex
            expected.append((command_topic, 'recorder'))
    orch = Orchestrator(ns, lockstep, open_loop=exp.open_loop)
    orch.watch_drivers([f'{s.fq_name}: driver' for s in specs if s.executable == 'regulator_driver'])
    for rec in (s for s in specs if s.executable == 'recorder'):
        orch.watch_recorder(rec.fq_name)
    runner = GraphRunner(specs, out / 'logs', echo=echo)
    try:
        runner.start()
        orch.wait_wired(expected, runner, timeout=60.0)
        if graph != 'sim':   # the devices (or stand-ins) first: IMU streaming, regulator feedback
            from sensor_msgs.msg import FluidPressure, Imu
            orch.wait_streaming([(f'{ns}/imu/data', Imu), (f'{ns}/pressure', FluidPressure)], runner,
                                timeout=30.0)
        if lockstep:
            t0_ns = 0
        else:
            t0_ns = orch.node.get_clock().now().nanoseconds + int(1.0e9)
        if exp.open_loop:
            orch.send_pressure_schedule(exp, t0_ns)
        else:
            orch.send_commands(exp, t0_ns)
        if lockstep:
            # the graph reports a subscription slightly before the DDS writer has matched it;
            # a short settle keeps the very first samples from being lost to the recorder
            orch.spin(0.5)
            orch.start_sim()
        t_start_wall = time.monotonic()
        end_sim = exp.duration - 0.5 / float(cfg['simulator'].get('step_rate', 500.0)) if lockstep else None
        end_wall = t_start_wall + exp.duration + 1.0 if not lockstep else None
        while True:
            orch.spin(0.05)
            orch.check(runner)
            if lockstep:
                if orch.sim_time is not None and orch.sim_time >= end_sim:
                    break
                if time.monotonic() - orch.last_clock_wall > stall_timeout:
                    raise ExperimentError(f'lockstep stalled at t={orch.sim_time} s for {stall_timeout:.0f} s '
                                          f'(see logs in {out / "logs"})')
            elif time.monotonic() >= end_wall:
                break
        elapsed = time.monotonic() - t_start_wall   # the run itself (real-time factor), not the drain
        if lockstep:  # nothing new is produced: wait until the recorder has taken everything
            orch.wait_recorder_quiet(quiet=0.6, timeout=30.0)
        else:
            orch.spin(1.0)
    finally:
        codes = runner.stop()
        orch.close()
    bad = {n: c for n, c in codes.items() if c not in (0, None)}
    if bad:
        print(f'warning: nodes exited non-zero at shutdown: {bad}', file=sys.stderr)
    (out / 'timing.json').write_text(json.dumps({
        'experiment_duration_s': exp.duration, 'wall_s': elapsed,
        'real_time_factor': exp.duration / elapsed if elapsed > 0 else None}, indent=1))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free experiment', description='Run a named experiment, record, report.')
    ap.add_argument('name', nargs='?', help='experiment name or alias (see --list)')
    ap.add_argument('--list', action='store_true', help='list experiments')
    ap.add_argument('--clock', choices=['lockstep', 'realtime'], default='lockstep')
    ap.add_argument('--graph', default='sim', choices=sorted(graphs.GRAPHS))
    ap.add_argument('--config', help='graph YAML file or shipped config name (default: sim.yaml; '
                    'rig: rig_bucknell.yaml = real hardware; rig_simulated = stand-ins)')
    ap.add_argument('--out', help='run directory (default runs/<name>-<time>)')
    ap.add_argument('--storage', choices=['mcap', 'sqlite3'])
    ap.add_argument('--rate', type=float, help='sample/control rate, Hz')
    ap.add_argument('--imu-profile', choices=['ideal', 'bno055', 'razor', 'vmu931'])
    ap.add_argument('--regulator', choices=['ideal', 'enfield_tr'])
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                    help='node parameter / graph setting override; for sweeps also sweep.KEY=VALUE '
                         '(p_max_psi, n_steps, hold, repeats, settle_fraction)')
    ap.add_argument('--no-report', action='store_true')
    ap.add_argument('--echo', action='store_true', help='node output to this terminal')
    a = ap.parse_args(argv)
    try:
        table = load_experiments()
        if a.list or not a.name:
            for n, e in table.items():
                print(f'{n:8} ({", ".join(e.get("aliases", []))}): {e.get("description", "")}')
            return 0 if a.list else 2
        name, entry = resolve(a.name, table)
        entry, a.set = experiment_overrides(name, entry, a.set)
        exp = from_config(name, entry)
        cfg = build_config(exp, a)
        if a.storage:
            cfg.setdefault('recorder', {})['storage'] = a.storage
        out = Path(a.out or Path('runs') / f'{name}-{_dt.datetime.now():%Y%m%d-%H%M%S}').resolve()
        if (out / 'bag').exists():
            raise ExperimentError(f'{out / "bag"} already exists; choose another --out')
        print(f'{name}: {exp.description}\n  {a.clock} on the {a.graph} graph -> {out}', flush=True)
        if exp.open_loop:
            sw = exp.sweep
            print(f'  open loop: 0 → {sw["p_max_pa"] / PSI:.2f} psi → 0 in {sw["n_steps"]} steps, '
                  f'{sw["hold"]:g} s holds, {sw["repeats"]} cycle(s) = {exp.duration:g} s', flush=True)
        run_experiment(exp, cfg, out, graph=a.graph, echo=a.echo)
    except (ExperimentError, LaunchError, ValueError, OSError, yaml.YAMLError) as exc:
        print(f'experiment failed: {exc}', file=sys.stderr)
        return 1
    timing = json.loads((out / 'timing.json').read_text())
    print(f'run finished: {exp.duration:g} s of experiment in {timing["wall_s"]:.1f} s wall '
          f'({timing["real_time_factor"]:.1f}x real time)')
    if not a.no_report:
        from free_bringup.report import format_table, report_run
        try:
            metrics = report_run(out)
        except Exception as exc:  # report problems must not hide that the bag exists
            print(f'report failed ({exc}); the bag is in {out / "bag"}', file=sys.stderr)
            return 1
        print(format_table(metrics))
    print(f'run directory: {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
