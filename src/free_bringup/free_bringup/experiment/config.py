"""An experiment's graph config: the experiments table (``config/experiments.yaml``), name
lookup, the graph YAML + the experiment's gains / parameter set / rate + ``--set``
overrides, and the open-loop (sweep) variant of the config.  No rclpy."""
from __future__ import annotations

import os

import yaml

from free_bringup.experiment.schedules import SWEEP_KEYS, Experiment
from free_bringup.graph import registry
from free_bringup.graph.launcher import apply_overrides, apply_params, load_config
from free_common.units import PSI


class ExperimentError(RuntimeError):
    pass


def shipped_experiments_path() -> str:
    from ament_index_python.packages import get_package_share_directory
    return os.path.join(get_package_share_directory('free_bringup'), 'config', 'experiments.yaml')


def load_experiments(path: str | None = None) -> dict:
    """The experiments of ``path`` (default: the shipped table), checked
    (:mod:`free_bringup.experiment.schema`; a bad file raises one ``FileError`` line)."""
    from free_bringup.experiment.schema import check_file
    return check_file(path or shipped_experiments_path())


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
    if exp.open_loop and args.graph not in registry.OPEN_LOOP_GRAPHS:
        raise ExperimentError(f'{exp.kind} experiments run open loop (no controller); the {args.graph!r} '
                              f'graph has no open-loop variant yet (available: '
                              f'{", ".join(sorted(registry.OPEN_LOOP_GRAPHS))})')
    if not sim:
        if args.clock == 'lockstep':
            raise ExperimentError('lockstep needs the simulator: use --clock realtime with --graph rig')
        if args.imu_profile or args.regulator:
            raise ExperimentError('--imu-profile/--regulator choose simulator stand-ins; on the rig graph the '
                                  'devices come from the config (--config rig_simulated for the stand-ins)')
    cfg = load_config(args.config, args.graph)
    cfg['clock_mode'] = args.clock
    if sim and args.clock == 'lockstep':
        # the composed process (simulator + controller + recorder, no DDS per step) unless
        # asked for the distributed graph; both give the same messages and stamps
        # (test/test_composed_lockstep.py)
        cfg.setdefault('composed', not getattr(args, 'distributed', False))
    cfg.setdefault('controller', {})
    cfg['controller'].update(exp.controller)
    cfg['controller']['params_set'] = exp.params_set
    cfg['controller']['p_max'] = min(float(cfg['controller'].get('p_max', exp.p_max_pa)), exp.p_max_pa)
    if sim:
        cfg.setdefault('simulator', {})
        cfg['simulator']['params_set'] = exp.params_set
        # lockstep: stop at the end; realtime: the simulator runs from its own start, before the
        # wiring wait and the commands' start (now + 1 s), so a duration counted from there cut
        # runs short on a loaded machine — it runs until the graph is stopped instead
        cfg['simulator']['duration'] = exp.duration if args.clock == 'lockstep' else 0.0
        cfg['simulator'].update(getattr(exp, 'simulator', None) or {})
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
    params = getattr(args, 'params_checked', None)
    if params is not None:
        exp.params_set = params[1]
    apply_params(cfg, params)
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
    if exp.kind != 'sweep':   # the file's p_max_psi bounds the program; never above the graph's clamp
        cmd['p_max'] = min(float(cmd['p_max']), exp.p_max_pa)
    if rate:
        cmd['rate'] = rate
    sweep_top = exp.p_top
    if sweep_top > float(cmd['p_max']) * (1 + 1e-9):
        raise ExperimentError(f'{exp.kind} p_max {sweep_top:.0f} Pa is above the command clamp '
                              f'pressure_schedule.p_max = {float(cmd["p_max"]):.0f} Pa')
    if 'simulator' in cfg:
        from free_sim.model import critical_pressure, load_parameter_set, static_equilibrium
        fp = load_parameter_set(cfg['simulator'].get('params_set', exp.params_set),
                                cfg['simulator'].get('params_file') or None)
        try:
            static_equilibrium(fp, sweep_top)
        except RuntimeError:
            p_crit = critical_pressure(fp, p_max=sweep_top)
            raise ExperimentError(
                f'{exp.kind} p_max {sweep_top / PSI:.2f} psi: the simulated FREE ({exp.params_set}) has no static '
                f'equilibrium above {p_crit / PSI:.2f} psi (the fibres unwind, Eq. 2.2); '
                f'choose e.g. {"--set sweep.p_max_psi=" if exp.kind == "sweep" else "levels below "}'
                f'{0.85 * p_crit / PSI:.1f}') from None


def experiment_overrides(name: str, entry: dict, sets: list[str]) -> tuple[dict, list[str]]:
    """Split ``--set`` items: ``sweep.KEY=VALUE`` change a sweep experiment's settings
    (``p_max_psi``, ``n_steps``, ``hold``, ``repeats``, ``settle_fraction``); the rest are
    graph/node overrides.  Returns (updated copy of the entry, remaining items)."""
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
