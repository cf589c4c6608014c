"""``./free experiment NAME``: run a named experiment through the real node graph.

1. start simulator (or rig drivers), controller and recorder as separate processes;
2. wait until the graph is wired (every expected subscription matched);
3. send the experiment's timed commands (latched ``rotation_trajectory`` messages,
   acknowledged by the controller and the recorder) and start the simulator;
4. wait for the end of the experiment (sim time in lockstep, wall time in realtime),
   watching that no node dies; stop the graph (the recorder closes the bag);
5. derive ``metrics.json`` and ``plot.png`` from the bag alone (``free_analysis.report``)
   and print the run directory and a short table.

Open-loop experiments (kind ``sweep``: the static pressure sweep of thesis Sec. 6.1) run
the graph's open-loop variant (``registry.OPEN_LOOP_GRAPHS``: free_control's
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

from free_bringup.experiment.config import (
    ExperimentError,
    build_config,
    experiment_overrides,
    load_experiments,
    resolve,
    shipped_experiments_path,
)
from free_bringup.experiment.orchestrator import Orchestrator
from free_bringup.experiment.schedules import Experiment, from_config
from free_bringup.graph import registry
from free_bringup.graph.config import SettingError, arm_link_guard
from free_bringup.graph.launcher import FrontEndSignals, GraphRunner, Interrupted, LaunchError
from free_bringup.graph.preflight import RunDirError, preflight, runs_base, unique_run_dir
from free_bringup.graph.sim import SIM_TOPICS
from free_bringup.graph.spec import hosted
from free_common import contract, network
from free_common.units import PSI, positive_finite
from free_common.yaml_marks import FileError, load_marked
from free_sim.params import available_parameter_sets
from free_sim.params_file import resolve_params_spec


def run_experiment(exp: Experiment, cfg: dict, out: Path, graph: str = 'sim', echo: bool = False,
                   stall_timeout: float = 30.0) -> Path:
    lockstep = cfg.get('clock_mode') == 'lockstep'
    ns = contract.channel_namespace(cfg.get('channel', 0))
    rate = float(cfg.get('simulator', {}).get('step_rate') or cfg.get('controller', {}).get('rate') or 500.0)
    try:  # before any node starts: a clear error, not a dead recorder after the wiring timeout
        preflight(out, cfg, expected_messages=int((exp.duration + 2.0) * rate * len(SIM_TOPICS)))
    except RunDirError as exc:
        raise ExperimentError(str(exc)) from None
    meta = exp.metadata()
    commander = 'pressure_schedule' if exp.open_loop else 'controller'   # who publishes pressure_cmd
    command_topic = f'{ns}/pressure_schedule' if exp.open_loop else f'{ns}/rotation_trajectory'
    meta.update({'graph': graph, 'clock_mode': cfg.get('clock_mode'), 'channel': int(cfg.get('channel', 0)),
                 'params_file': (cfg.get('simulator') or cfg.get('controller') or {}).get('params_file') or None,
                 'gains': None if exp.open_loop else {k: cfg['controller'].get(k) for k in ('kp', 'ki', 'kd')},
                 'p_max': cfg[commander].get('p_max', 10.0 * 6894.757293168),
                 'config': cfg})
    cfg.setdefault('recorder', {})
    cfg['recorder'].setdefault('bag_path', str(out / 'bag'))
    cfg['recorder']['metadata_json'] = json.dumps(meta, default=str)
    specs = (registry.OPEN_LOOP_GRAPHS if exp.open_loop else registry.GRAPHS)[graph](cfg)
    nodes = hosted(specs)    # a composed lockstep process hosts several nodes
    composed = len(nodes) != len(specs)
    (out / 'run.yaml').write_text(yaml.safe_dump({'experiment': exp.name, 'metadata': meta}, sort_keys=False))
    # who takes the commands: the simulator, or the regulator driver once it is configured
    # (a driver that failed to open its DAQ never subscribes: the run stops here)
    # (composed: both hot topics are handed over in-process, without subscriptions)
    expected = [] if composed else [(f'{ns}/pressure_cmd', 'simulator' if graph == 'sim' else 'regulator')]
    camera = any(s.executable == 'rotation_fusion' for s in nodes)
    if (not exp.open_loop or lockstep) and not composed:   # open loop reads imu/data only for the stamps
        # camera: true — the controller reads imu/fused (the open-loop schedule still imu/data)
        expected.append((f'{ns}/imu/fused' if camera and not exp.open_loop else f'{ns}/imu/data', commander))
    if camera:
        expected += [(f'{ns}/imu/data', 'rotation_fusion'), (f'{ns}/camera/cap_pose', 'rotation_fusion'),
                     (f'{ns}/camera/image_raw', 'camera_tracker')]
        if graph == 'sim':
            expected.append((f'{ns}/sim/state', 'camera_sim'))
    expected.append((command_topic, commander))
    for rec in (s for s in nodes if s.name == 'recorder'):
        expected += [(t, 'recorder') for t in rec.parameters.get('topics') or []
                     if not t.endswith('rotation_setpoint')]
        if (command_topic, 'recorder') not in expected:   # rig: recorded by regex
            expected.append((command_topic, 'recorder'))
    # armed: the graph's processes import their code while this front end makes its node and
    # looks for another bench; they join the domain on go()
    runner = GraphRunner(specs, out / 'logs', echo=echo)
    runner.start(armed=True)
    try:
        orch = Orchestrator(ns, lockstep, open_loop=exp.open_loop)
    except BaseException:
        runner.call_off()
        raise
    asked = None   # when the operator's signal came: the stop's deadline counts from it
    try:
        # open-loop lockstep with the camera as the measurement: the stand-in renders every due
        # frame, late if need be (graph.camera every_frame); the run ends when the last one is in
        cam_sim = next((s for s in nodes if s.executable == 'camera_sim'), None) \
            if lockstep and exp.open_loop else None
        if cam_sim is not None:
            orch.watch_camera(f'{ns}/camera/camera_info')
        orch.watch_drivers([f'{s.fq_name}: driver' for s in specs if s.executable == 'regulator_driver'])
        for rec in (s for s in nodes if s.executable == 'recorder'):
            orch.watch_recorder(rec.fq_name)
        # another bench on this domain (same node names / command topic): refuse, do not deadlock
        from free_bringup.graph.liveness import find_other_bench
        other = find_other_bench(orch.node, specs, spin=orch.spin)
        if other:
            runner.call_off()
            raise ExperimentError(other)
        runner.go()
        orch.wait_wired(expected, runner, timeout=60.0)
        if graph != 'sim':   # the devices (or stand-ins) first: IMU streaming, regulator feedback
            from sensor_msgs.msg import FluidPressure, Imu
            orch.wait_streaming([(f'{ns}/imu/data', Imu), (f'{ns}/pressure', FluidPressure)], runner,
                                timeout=30.0)
            # the controller publishes 0 Pa while idle: wait until those reach the driver
            for reg in (s for s in specs if s.executable == 'regulator_driver' and not exp.open_loop):
                orch.wait_commands_reach_driver(f'{reg.fq_name}: channel {int(cfg.get("channel", 0))}',
                                                runner, timeout=30.0)
        if lockstep:
            t0_ns = 0
        else:
            t0_ns = orch.node.get_clock().now().nanoseconds + int(1.0e9)
        if exp.open_loop:
            orch.send_pressure_schedule(exp, t0_ns, runner)
        else:
            orch.send_commands(exp, t0_ns, runner)
        if lockstep:
            # the graph reports a subscription slightly before the DDS writer has matched it;
            # a short settle keeps the very first samples from being lost to the recorder
            # (composed: the hosted recorder takes the process's own topics in-process)
            if not composed:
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
        if cam_sim is not None:
            proc = next(p for p in runner.procs if p.spec.executable == 'camera_sim')
            fps = float(cam_sim.parameters.get('fps', 15.0))
            late = orch.wait_camera_caught_up(end_sim - 1.0 / fps - max(2.0 / rate, 0.02),
                                              lambda: proc.popen.poll() is None)
            if late:
                print(f'warning: camera frames of the last {orch.sim_time - (orch.camera_stamp or 0.0):.1f} s '
                      f'of sim time missing ({late})', file=sys.stderr, flush=True)
        # the run itself (real-time factor; with every_frame the camera's catch-up), not the drain
        elapsed = time.monotonic() - t_start_wall
        if lockstep:  # nothing new is produced: wait until the recorder has taken everything
            orch.wait_recorder_quiet(quiet=0.6, timeout=30.0)
        else:
            orch.spin(1.0)
    except Interrupted as exc:
        asked = exc.at
        raise
    finally:
        try:   # the front end's readers go first: no stopping node's flush waits for their acks
            orch.close()
        finally:
            codes = runner.stop(since=asked)
    bad = {n: c for n, c in codes.items() if c not in (0, None)}
    from free_recording.recorder import WriteFailed
    lost = [p for p in runner.procs if p.popen.returncode == WriteFailed.code]
    if lost:   # the recording stopped (disk full mid-run): its one line is the experiment's error
        from free_bringup.graph.liveness import last_error
        raise ExperimentError(last_error(lost[0]) or f'the recording failed (see {lost[0].log_path})')
    if bad:
        print(f'warning: nodes exited non-zero at shutdown: {bad}', file=sys.stderr)
    try:
        (out / 'timing.json').write_text(json.dumps({
            'experiment_duration_s': exp.duration, 'wall_s': elapsed,
            'real_time_factor': exp.duration / elapsed if elapsed > 0 else None}, indent=1))
    except OSError as exc:
        raise ExperimentError(f'cannot write {out / "timing.json"}: {exc.strerror or exc}; the bag is in '
                              f'{out / "bag"}') from None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free experiment', description='Run a named experiment, record, report.')
    ap.add_argument('name', nargs='?', help='experiment name or alias (see --list), or an experiment file '
                    'PATH.yaml / PATH.yaml:NAME (docs/experiments.md)')
    ap.add_argument('--list', action='store_true', help='list experiments (of the file given, else the shipped ones)')
    ap.add_argument('--check', action='store_true',
                    help='only validate the experiment file (and --params); start nothing')
    ap.add_argument('--params', metavar='PATH.yaml[:SET]',
                    help='FREE parameter file (free_params.yaml schema): the simulated FREE and the '
                         "controller's model; the experiment's params_set is replaced")
    ap.add_argument('--clock', choices=['lockstep', 'realtime'], default='lockstep')
    ap.add_argument('--graph', default='sim', choices=sorted(registry.GRAPHS))
    ap.add_argument('--config', help='graph YAML file or shipped config name (default: sim.yaml; '
                    'rig: rig_bucknell.yaml = real hardware; rig_simulated = stand-ins)')
    ap.add_argument('--out', help='run directory (default runs/<name>-<time>)')
    ap.add_argument('--storage', choices=['mcap', 'sqlite3'])
    ap.add_argument('--rate', type=positive_finite, help='sample/control rate, Hz')
    ap.add_argument('--imu-profile', choices=['ideal', 'bno055', 'razor', 'vmu931'])
    ap.add_argument('--regulator', choices=['ideal', 'enfield_tr'])
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                    help='node parameter / graph setting override; for sweeps also sweep.KEY=VALUE '
                         '(p_max_psi, n_steps, hold, repeats, settle_fraction)')
    ap.add_argument('--composed', dest='distributed', action='store_false',
                    help='lockstep (default): simulator, controller and recorder in one process, stepped '
                         'without DDS (same as --set composed=true)')
    ap.add_argument('--distributed', action='store_true',
                    help='lockstep: simulator, controller and recorder as separate processes over DDS '
                         '(same as --set composed=false)')
    # one dest for both flags: argparse would take the first one's default (store_false: True)
    ap.set_defaults(distributed=False)
    ap.add_argument('--no-report', action='store_true')
    ap.add_argument('--echo', action='store_true', help='node output to this terminal')
    network.add_arguments(ap)
    a = ap.parse_args(argv)
    # SIGINT, SIGTERM, SIGHUP: leave the run, stop the graph in order (controller first,
    # regulator vents, recorder closes the bag last); further signals wait for that
    with FrontEndSignals(raising=True):
        try:
            return _main(a)
        except Interrupted as exc:
            print(f'experiment interrupted ({exc}): graph stopped', file=sys.stderr, flush=True)
            return 128 + exc.signum


def select(a):
    """The experiment (name, entry) and the checked ``--params`` of the command line, or a
    :class:`FileError` naming file, line and key — before anything (rclpy included) starts."""
    from free_bringup.experiment import schema
    if a.name and schema.is_file_spec(a.name):
        path, pick = schema.parse_spec(a.name)
        if not os.path.isfile(path):
            raise FileError(path, None, '', 'no such experiment file')
        table = schema.check_file(path)
    else:
        path, pick, table = None, None, load_experiments()
    a.params_checked = resolve_params_spec(a.params) if a.params else None
    sets = None if a.params_checked else set(available_parameter_sets())
    if a.list or not a.name:
        return path, table, None, None
    if path is not None:
        name, entry = schema.pick(path, table, pick)
    else:
        name, entry = resolve(a.name, table)
    if sets is not None and entry['params_set'] not in sets:
        # a user's file names a set the shipped parameter file lacks: refuse at its line
        m = load_marked(path or shipped_experiments_path())
        raise m.error((name, 'params_set'), f'missing parameter set {entry["params_set"]!r} (give --params '
                                            f'PATH.yaml[:SET]); available: {", ".join(sorted(sets))}')
    return path, table, name, entry


def _main(a) -> int:
    out = None
    try:
        try:
            path, table, name, entry = select(a)
        except FileError as exc:
            print(f'experiment: {exc}', file=sys.stderr)
            return 2
        if a.list or not a.name:
            for n, e in table.items():
                print(f'{n:8} ({", ".join(e.get("aliases", []))}): {e.get("description", "")}')
            return 0 if a.list else 2
        if a.check:
            print(f'{path or "shipped experiments"}: {len(table)} experiment(s) OK'
                  + (f'; --params {a.params_checked[0]}:{a.params_checked[1]} OK' if a.params_checked else ''))
            return 0
        entry, a.set = experiment_overrides(name, entry, a.set)
        exp = from_config(name, entry)
        cfg = build_config(exp, a)
        if a.storage:
            cfg.setdefault('recorder', {})['storage'] = a.storage
        # refused before the run directory exists; applied before rclpy starts (every node inherits it)
        reach = network.resolve(a.peers, a.network, a.domain, cfg.get('network'))
        network.apply(reach)
        armed = arm_link_guard(cfg, reach) if a.graph != 'module' else ''
        if a.out:
            out = Path(a.out).resolve()
        else:   # exclusive create: two runs started in the same second get two directories
            out = unique_run_dir(runs_base() / f'{name}-{_dt.datetime.now():%Y%m%d-%H%M%S}').resolve()
        if (out / 'bag').exists():
            raise ExperimentError(f'{out / "bag"} already exists; choose another --out')
        print(f'{name}: {exp.description}\n  {a.clock} on the {a.graph} graph -> {out}', flush=True)
        print(f'  {reach.describe()}' + (f'; {armed}' if armed else ''), flush=True)
        if exp.open_loop:
            sw = exp.sweep
            print(f'  open loop: 0 → {sw["p_max_pa"] / PSI:.2f} psi → 0 in {sw["n_steps"]} steps, '
                  f'{sw["hold"]:g} s holds, {sw["repeats"]} cycle(s) = {exp.duration:g} s', flush=True)
        run_experiment(exp, cfg, out, graph=a.graph, echo=a.echo)
    except (SettingError, network.NetworkError) as exc:   # a --set / network setting refused: nothing started
        print(f'experiment: {exc}', file=sys.stderr)
        return 2
    except (ExperimentError, LaunchError, RunDirError, ValueError, OSError, yaml.YAMLError) as exc:
        print(f'experiment failed: {exc}', file=sys.stderr)
        return 1
    timing = json.loads((out / 'timing.json').read_text())
    print(f'run finished: {exp.duration:g} s of experiment in {timing["wall_s"]:.1f} s wall '
          f'({timing["real_time_factor"]:.1f}x real time)')
    if not a.no_report:
        from free_analysis.report import format_table, report_run
        shown = []

        def _table(metrics):   # printed before the plots are drawn
            print(format_table(metrics), flush=True)
            shown.extend(metrics.get('warnings') or [])
        try:
            metrics = report_run(out, on_metrics=_table)
        except Exception as exc:  # report problems must not hide that the bag exists
            print(f'report failed ({exc}); the bag is in {out / "bag"}', file=sys.stderr)
            return 1
        for w in (metrics.get('warnings') or [])[len(shown):]:   # the plots' own (e.g. plot failed)
            print(f'warning: {w}')
    print(f'run directory: {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
