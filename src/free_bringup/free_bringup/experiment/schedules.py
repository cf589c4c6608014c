"""Experiment schedules as timed commands (plain Python, no rclpy).

An experiment is a list of :class:`Command`: at ``start`` seconds after the experiment's
time zero, the controller starts a new reference from a list of ``(time_from_start,
position_rad)`` waypoints.  A single waypoint at 0 s is a step (thesis Fig. 6.16); one at
``move_time`` is a cubic move with zero end rates (corrected Eq. 3.29, Fig. 6.17).  On the
wire each command is a ``trajectory_msgs/JointTrajectory`` whose ``header.stamp`` is the
start time, so the controller applies it at exactly that sample — in lockstep the result
does not depend on message arrival order.

An open-loop experiment (kind ``sweep``, :func:`sweep_experiment`) has no controller and no
commands; its ``pressure_schedule`` goes out the same way on the ``pressure_schedule``
topic, to free_control's ``pressure_schedule`` node.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Command:
    start: float                       # s after experiment time zero
    waypoints: tuple                   # ((time_from_start s, position rad), ...)


@dataclass
class Experiment:
    name: str
    description: str
    kind: str                          # 'steps' | 'trajectory' | 'sweep' (open loop, no controller)
    params_set: str
    commands: list = field(default_factory=list)
    duration: float = 0.0
    controller: dict = field(default_factory=dict)
    setpoints: list = field(default_factory=list)  # rad, for reports
    rate: float | None = None          # control/sample rate the experiment needs, Hz
    # simulator stand-ins the experiment is defined with (imu_profile, regulator_profile);
    # --imu-profile / --regulator override them
    simulator: dict = field(default_factory=dict)
    # open loop ('sweep'): [(t s, gauge pressure Pa), ...] held from t on (pressure_schedule
    # topic), and the sweep's settings (p_max_pa, n_steps, hold, repeats, settle_fraction)
    pressure_schedule: list = field(default_factory=list)
    sweep: dict = field(default_factory=dict)

    @property
    def open_loop(self) -> bool:
        return self.kind == 'sweep'

    def metadata(self) -> dict:
        meta = {'experiment': self.name, 'kind': self.kind, 'description': self.description,
                'params_set': self.params_set, 'duration': self.duration,
                'setpoints': self.setpoints, 'rate': self.rate,
                'commands': [{'start': c.start, 'waypoints': [list(w) for w in c.waypoints]}
                             for c in self.commands]}
        if self.open_loop:
            meta['pressure_schedule'] = [[float(t), float(p)] for t, p in self.pressure_schedule]
            meta['sweep'] = dict(self.sweep)
        return meta


def step_sequence(setpoints_rad, hold: float) -> list[Command]:
    """Steps to each set-point, held ``hold`` s each (Fig. 6.16)."""
    _check(setpoints_rad, hold)
    return [Command(i * hold, ((0.0, float(p)),)) for i, p in enumerate(setpoints_rad)]


def cubic_moves(setpoints_rad, hold: float, move_time: float) -> list[Command]:
    """A ``move_time`` cubic move to each set-point every ``hold`` s (Fig. 6.17)."""
    _check(setpoints_rad, hold)
    if not 0.0 < move_time <= hold:
        raise ValueError(f'move_time must be in (0, hold={hold}], got {move_time}')
    return [Command(i * hold, ((float(move_time), float(p)),)) for i, p in enumerate(setpoints_rad)]


def _check(setpoints, hold):
    if not setpoints:
        raise ValueError('an experiment needs at least one set-point')
    if not all(math.isfinite(p) for p in setpoints):
        raise ValueError('set-points must be finite')
    if not (math.isfinite(hold) and hold > 0):
        raise ValueError(f'hold must be > 0 s, got {hold}')


SWEEP_KEYS = {'p_max_psi': 5.0, 'n_steps': 5, 'hold': 2.0, 'repeats': 2, 'settle_fraction': 0.5}
# 'n_steps': 100000000 once allocated 24 GB; these bounds keep a sweep under ~1e6 levels
SWEEP_BOUNDS = {'p_max_psi': (0.0, 145.0), 'n_steps': (1, 1000), 'hold': (0.01, 3600.0), 'repeats': (1, 100),
                'settle_fraction': (0.0, 1.0)}


def sweep_experiment(name: str, entry: dict) -> Experiment:
    """Static pressure sweep (thesis Sec. 6.1, Figs. 6.1-6.5), open loop: 0 → p_max → 0 in
    ``n_steps`` equal steps each way, each level held ``hold`` s, ``repeats`` cycles
    (:func:`free_analysis.sweep.sweep_schedule`).  ``settle_fraction``: the first part of each
    hold left out of the statistics (:func:`free_analysis.sweep.sweep_statistics`)."""
    from free_analysis.sweep import PSI, sweep_duration, sweep_schedule
    cfg = {k: entry.get(k, v) for k, v in SWEEP_KEYS.items()}
    for key, (lo, hi) in SWEEP_BOUNDS.items():   # size-like settings are bounded (memory, run time)
        v = cfg[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo <= v <= hi) or (
                key in ('n_steps', 'repeats') and v != int(v)):
            raise ValueError(f'experiment {name}: sweep.{key} must be a number in [{lo:g}, {hi:g}]'
                             f'{" (integer)" if key in ("n_steps", "repeats") else ""}, got {v!r}')
    p_max = float(cfg['p_max_psi']) * PSI
    hold = float(cfg['hold'])
    sf = float(cfg['settle_fraction'])
    if not 0.0 <= sf < 1.0:
        raise ValueError(f'experiment {name}: settle_fraction must be in [0, 1), got {sf}')
    sched = sweep_schedule(p_max, int(cfg['n_steps']), hold, int(cfg['repeats']))
    return Experiment(name=name, description=str(entry.get('description', '')), kind='sweep',
                      params_set=str(entry.get('params_set', 'thesis_sec6_2_40deg')),
                      duration=float(entry.get('duration', sweep_duration(sched, hold))),
                      rate=float(entry['rate']) if entry.get('rate') else None,
                      pressure_schedule=sched,
                      sweep={'p_max_pa': p_max, 'n_steps': int(cfg['n_steps']), 'hold': hold,
                             'repeats': int(cfg['repeats']), 'settle_fraction': sf})


def from_config(name: str, entry: dict) -> Experiment:
    """Build an :class:`Experiment` from one ``config/experiments.yaml`` entry."""
    kind = entry.get('kind', 'steps')
    if kind == 'sweep':
        return sweep_experiment(name, entry)
    sp = [math.radians(float(x)) for x in entry.get('setpoints_deg', [])]
    hold = float(entry.get('hold', 3.0))
    if kind == 'steps':
        cmds = step_sequence(sp, hold)
    elif kind == 'trajectory':
        cmds = cubic_moves(sp, hold, float(entry.get('move_time', 1.5)))
    else:
        raise ValueError(f'experiment {name}: unknown kind {kind!r} (steps | trajectory | sweep)')
    return Experiment(name=name, description=str(entry.get('description', '')), kind=kind,
                      params_set=str(entry.get('params_set', 'thesis_sec6_2_40deg')),
                      commands=cmds, duration=float(entry.get('duration', hold * len(sp))),
                      controller=dict(entry.get('controller', {})), setpoints=sp,
                      rate=float(entry['rate']) if entry.get('rate') else None,
                      simulator=_stand_ins(name, entry.get('simulator')))


SIMULATOR_KEYS = {'imu_profile': ('ideal', 'bno055', 'razor', 'vmu931'), 'regulator_profile': ('ideal', 'enfield_tr')}


def _stand_ins(name: str, entry) -> dict:
    """An experiment's ``simulator:`` entry: the stand-in profiles it is defined with."""
    if entry is None:
        return {}
    if not isinstance(entry, dict):
        raise ValueError(f'experiment {name}: simulator must be a mapping of {", ".join(SIMULATOR_KEYS)}')
    for k, v in entry.items():
        if k not in SIMULATOR_KEYS:
            raise ValueError(f'experiment {name}: unknown simulator key {k!r} (known: {", ".join(SIMULATOR_KEYS)})')
        if v not in SIMULATOR_KEYS[k]:
            raise ValueError(f'experiment {name}: simulator.{k} must be one of {", ".join(SIMULATOR_KEYS[k])}, '
                             f'got {v!r}')
    return dict(entry)
