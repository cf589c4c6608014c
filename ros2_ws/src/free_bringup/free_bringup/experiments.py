"""``./free experiment NAME``: run a named experiment through the real node graph.

1. start simulator (or rig drivers), controller and recorder as separate processes;
2. wait until the graph is wired (every expected subscription matched);
3. send the experiment's timed commands (latched ``rotation_trajectory`` messages,
   acknowledged by the controller and the recorder) and start the simulator;
4. wait for the end of the experiment (sim time in lockstep, wall time in realtime),
   watching that no node dies; stop the graph (the recorder closes the bag);
5. derive ``metrics.json`` and ``plot.png`` from the bag alone (``free_bringup.report``)
   and print the run directory and a short table.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import sys
import time
from pathlib import Path

import yaml

from free_bringup import graphs
from free_bringup.launcher import GraphRunner, LaunchError, apply_overrides, describe_death, load_config
from free_bringup.schedule import Experiment, from_config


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
    cfg = load_config(args.config, 'sim' if args.graph == 'sim' else args.graph)
    cfg['clock_mode'] = args.clock
    if args.graph != 'sim' and args.clock == 'lockstep':
        raise ExperimentError('lockstep needs the simulator: use --clock realtime with --graph rig')
    for node in ('simulator', 'controller'):
        cfg.setdefault(node, {})
    cfg['controller'].update(exp.controller)
    cfg['controller']['params_set'] = exp.params_set
    if args.graph == 'sim':
        cfg['simulator']['params_set'] = exp.params_set
        cfg['simulator']['duration'] = exp.duration + (0.0 if args.clock == 'lockstep' else 2.0)
        if args.imu_profile:
            cfg['simulator']['imu_profile'] = args.imu_profile
        if args.regulator:
            cfg['simulator']['regulator_profile'] = args.regulator
    rate = args.rate or exp.rate
    if rate:
        cfg['controller']['rate'] = rate
        if args.graph == 'sim':
            cfg['simulator']['step_rate'] = rate
            cfg['simulator']['imu_rate'] = rate
    cfg = apply_overrides(cfg, args.set)
    return cfg


class Orchestrator:
    """In-process rclpy node that wires, starts and watches an experiment."""

    def __init__(self, namespace: str, lockstep: bool):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Bool
        from trajectory_msgs.msg import JointTrajectory
        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node('experiment', namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub_traj = self.node.create_publisher(JointTrajectory, 'rotation_trajectory', latched)
        self.pub_run = self.node.create_publisher(Bool, 'sim/run', QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.sim_time = None
        self.last_clock_wall = time.monotonic()
        if lockstep:
            self.node.create_subscription(Clock, '/clock', self._on_clock, 10)

    def _on_clock(self, msg):
        self.sim_time = msg.clock.sec + msg.clock.nanosec * 1e-9
        self.last_clock_wall = time.monotonic()

    def spin(self, seconds: float):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.02, max(0.0, end - time.monotonic())))

    def wait_wired(self, expected: list[tuple[str, str]], runner: GraphRunner, timeout: float):
        """Wait until each (topic, node name) subscription exists."""
        deadline = time.monotonic() + timeout
        missing = expected
        while time.monotonic() < deadline:
            dead = runner.dead_required()
            if dead is not None:
                raise ExperimentError(describe_death(dead))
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
        from free_sim.msgs import stamp_from_ns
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

    def start_sim(self):
        from std_msgs.msg import Bool
        self.pub_run.publish(Bool(data=True))

    def close(self):
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def run_experiment(exp: Experiment, cfg: dict, out: Path, graph: str = 'sim', echo: bool = False,
                   stall_timeout: float = 30.0) -> Path:
    lockstep = cfg.get('clock_mode') == 'lockstep'
    ns = f'/free{int(cfg.get("channel", 0))}'
    out.mkdir(parents=True, exist_ok=True)
    meta = exp.metadata()
    meta.update({'graph': graph, 'clock_mode': cfg.get('clock_mode'), 'channel': int(cfg.get('channel', 0)),
                 'gains': {k: cfg['controller'].get(k) for k in ('kp', 'ki', 'kd')},
                 'p_max': cfg['controller'].get('p_max', 10.0 * 6894.757293168),
                 'config': cfg})
    cfg.setdefault('recorder', {})
    cfg['recorder'].setdefault('bag_path', str(out / 'bag'))
    cfg['recorder']['metadata_json'] = json.dumps(meta, default=str)
    specs = graphs.GRAPHS[graph](cfg)
    (out / 'run.yaml').write_text(yaml.safe_dump({'experiment': exp.name, 'metadata': meta}, sort_keys=False))
    expected = [(f'{ns}/pressure_cmd', 'simulator')] if graph == 'sim' else []
    expected += [(f'{ns}/imu/data', 'controller'), (f'{ns}/rotation_trajectory', 'controller')]
    for rec in (s for s in specs if s.name == 'recorder'):
        expected += [(t, 'recorder') for t in rec.parameters['topics'] if not t.endswith('rotation_setpoint')]
    orch = Orchestrator(ns, lockstep)
    runner = GraphRunner(specs, out / 'logs', echo=echo)
    try:
        runner.start()
        orch.wait_wired(expected, runner, timeout=60.0)
        if lockstep:
            t0_ns = 0
        else:
            t0_ns = orch.node.get_clock().now().nanoseconds + int(1.0e9)
        orch.send_commands(exp, t0_ns)
        if lockstep:
            orch.start_sim()
        t_start_wall = time.monotonic()
        end_sim = exp.duration - 0.5 / float(cfg['simulator'].get('step_rate', 500.0)) if lockstep else None
        end_wall = t_start_wall + exp.duration + 1.0 if not lockstep else None
        while True:
            orch.spin(0.05)
            dead = runner.dead_required()
            if dead is not None:
                raise ExperimentError(describe_death(dead))
            if lockstep:
                if orch.sim_time is not None and orch.sim_time >= end_sim:
                    break
                if time.monotonic() - orch.last_clock_wall > stall_timeout:
                    raise ExperimentError(f'lockstep stalled at t={orch.sim_time} s for {stall_timeout:.0f} s '
                                          f'(see logs in {out / "logs"})')
            elif time.monotonic() >= end_wall:
                break
        orch.spin(1.0)  # let the recorder drain the last samples
        elapsed = time.monotonic() - t_start_wall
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
    ap.add_argument('--config', help='graph YAML (default free_bringup/config/<graph>.yaml)')
    ap.add_argument('--out', help='run directory (default runs/<name>-<time>)')
    ap.add_argument('--storage', choices=['mcap', 'sqlite3'])
    ap.add_argument('--rate', type=float, help='sample/control rate, Hz')
    ap.add_argument('--imu-profile', choices=['ideal', 'bno055', 'razor', 'vmu931'])
    ap.add_argument('--regulator', choices=['ideal', 'enfield_tr'])
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE')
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
        exp = from_config(name, entry)
        cfg = build_config(exp, a)
        if a.storage:
            cfg.setdefault('recorder', {})['storage'] = a.storage
        out = Path(a.out or Path('runs') / f'{name}-{_dt.datetime.now():%Y%m%d-%H%M%S}').resolve()
        if (out / 'bag').exists():
            raise ExperimentError(f'{out / "bag"} already exists; choose another --out')
        print(f'{name}: {exp.description}\n  {a.clock} on the {a.graph} graph -> {out}', flush=True)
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
