"""Experiment schedules as timed commands (plain Python, no rclpy).

An experiment is a list of :class:`Command`: at ``start`` seconds after the experiment's
time zero, the controller starts a new reference from a list of ``(time_from_start,
position_rad)`` waypoints.  A single waypoint at 0 s is a step (thesis Fig. 6.16); one at
``move_time`` is a cubic move with zero end rates (corrected Eq. 3.29, Fig. 6.17).  On the
wire each command is a ``trajectory_msgs/JointTrajectory`` whose ``header.stamp`` is the
start time, so the controller applies it at exactly that sample — in lockstep the result
does not depend on message arrival order.

An open-loop experiment (kinds ``sweep`` (:func:`sweep_experiment`), ``pressure_program``
(explicit held levels) and ``excitation`` (:func:`excitation_program`: chirp, multisine,
PRBS)) has no controller and no commands; its ``pressure_schedule`` goes out the same way
on the ``pressure_schedule`` topic, to free_control's ``pressure_schedule`` node.  A
``trajectory`` with ``waypoints`` is one command: cubic segments through the user's
``(time, angle)`` points (free_control.trajectory.CubicTrajectory).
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
    kind: str                          # 'steps' | 'trajectory' | open loop (no controller): 'sweep',
                                       # 'pressure_program', 'excitation'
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
    excitation: dict = field(default_factory=dict)   # 'excitation': the signal's settings
    p_max_pa: float = 10.0 * 6894.757293168          # the commander's clamp (at most the graph's)

    @property
    def open_loop(self) -> bool:
        return self.kind in ('sweep', 'pressure_program', 'excitation')

    @property
    def p_top(self) -> float:
        """Highest pressure an open-loop program commands, Pa."""
        return max((float(p) for _, p in self.pressure_schedule), default=0.0)

    def metadata(self) -> dict:
        meta = {'experiment': self.name, 'kind': self.kind, 'description': self.description,
                'params_set': self.params_set, 'duration': self.duration,
                'setpoints': self.setpoints, 'rate': self.rate,
                'commands': [{'start': c.start, 'waypoints': [list(w) for w in c.waypoints]}
                             for c in self.commands]}
        if self.open_loop:
            meta['pressure_schedule'] = [[float(t), float(p)] for t, p in self.pressure_schedule]
            if self.sweep:
                meta['sweep'] = dict(self.sweep)
            if self.excitation:
                meta['excitation'] = dict(self.excitation)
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


OPEN_LOOP_KINDS = ('sweep', 'pressure_program', 'excitation')


def from_config(name: str, entry: dict) -> Experiment:
    """Build an :class:`Experiment` from one experiment entry, as checked by
    :func:`free_bringup.experiment.schema.check_entry` (defaults filled in)."""
    kind = entry.get('kind', 'steps')
    if kind == 'sweep':
        return sweep_experiment(name, entry)
    common = dict(name=name, description=str(entry.get('description', '')), kind=kind,
                  params_set=str(entry.get('params_set', 'thesis_sec6_2_40deg')),
                  rate=float(entry['rate']) if entry.get('rate') else None,
                  simulator=_stand_ins(name, entry.get('simulator')),
                  p_max_pa=float(entry.get('p_max_psi', 10.0)) * _PSI)
    if kind == 'pressure_program':
        sched = [(float(t), float(p) * _PSI) for t, p in entry['points']]
        return Experiment(**common, pressure_schedule=sched,
                          duration=float(entry.get('duration', sched[-1][0] + float(entry.get('hold', 1.0)))))
    if kind == 'excitation':
        sched = excitation_program(entry)
        return Experiment(**common, pressure_schedule=sched, excitation={
            k: entry[k] for k in ('signal', 'offset_psi', 'amplitude_psi', 'f_min_hz', 'f_max_hz', 'n_tones',
                                  'seed', 'settle', 'duration')},
            duration=float(entry['settle']) + float(entry['duration']) + 0.5)
    if kind == 'module':
        raise ValueError(f'experiment {name}: module experiments are checked but not run yet; run the module '
                         f'graph with ./free launch module and publish its motions')
    hold = float(entry.get('hold', 3.0))
    if kind == 'trajectory' and entry.get('waypoints'):
        wps = tuple((float(t), math.radians(float(a))) for t, a in entry['waypoints'])
        cmds = [Command(0.0, wps)]
        sp = [p for _, p in wps]
        duration = wps[-1][0] + float(entry.get('hold', 1.0))
    else:
        sp = [math.radians(float(x)) for x in entry.get('setpoints_deg', [])]
        if kind == 'steps':
            cmds = step_sequence(sp, hold)
        elif kind == 'trajectory':
            cmds = cubic_moves(sp, hold, float(entry.get('move_time', 1.5)))
        else:
            raise ValueError(f'experiment {name}: unknown kind {kind!r}')
        duration = hold * len(sp)
    return Experiment(**common, commands=cmds, duration=float(entry.get('duration', duration)),
                      controller=dict(entry.get('controller', {})), setpoints=sp)


def excitation_program(entry: dict) -> list:
    """Identification excitation as a staircase sampled at ``rate`` (``[(t s, Pa)]``):
    ``settle`` s at the offset, then ``duration`` s of the signal, then vent.

    * ``chirp``: linear sweep f_min → f_max, ``offset + amplitude·sin(2π(f0·t + (f1−f0)t²/2T))``;
    * ``multisine``: ``n_tones`` log-spaced tones in [f_min, f_max], Schroeder phases
      (φ_k = −πk(k−1)/n, low crest factor), scaled so its peak is ``amplitude``;
    * ``prbs``: a maximum-length 15-bit shift-register sequence (seeded), ``offset ± amplitude``,
      one bit per 1/(2·f_max) s (its spectrum is flat to ~0.44 of the bit rate).

    Every level stays in [offset − amplitude, offset + amplitude] ⊂ [0, p_max] (the schema
    checks that band)."""
    rate = float(entry.get('rate', 200.0))
    T, settle = float(entry['duration']), float(entry.get('settle', 1.0))
    off, amp = float(entry['offset_psi']), float(entry['amplitude_psi'])
    f0, f1 = float(entry['f_min_hz']), float(entry['f_max_hz'])
    n = max(1, int(round(T * rate)))
    ts = [k / rate for k in range(n)]
    sig = entry['signal']
    if sig == 'chirp':
        u = [math.sin(2 * math.pi * (f0 * t + (f1 - f0) * t * t / (2 * T))) for t in ts]
    elif sig == 'multisine':
        nt = int(entry.get('n_tones', 10))
        fs = [f0 * (f1 / f0) ** (k / (nt - 1)) if nt > 1 else f0 for k in range(nt)]
        ph = [-math.pi * k * (k - 1) / nt for k in range(1, nt + 1)]
        u = [sum(math.sin(2 * math.pi * f * t + p) for f, p in zip(fs, ph)) for t in ts]
        peak = max(abs(x) for x in u) or 1.0
        u = [x / peak for x in u]
    elif sig == 'prbs':
        state = (int(entry.get('seed', 1)) % 32767) or 1
        bit_t = 1.0 / (2.0 * f1)
        u, bit, next_t = [], 1.0, 0.0
        for t in ts:
            if t >= next_t - 1e-12:
                b = ((state >> 14) ^ (state >> 13)) & 1        # x^15 + x^14 + 1
                state = ((state << 1) | b) & 0x7FFF
                bit = 1.0 if b else -1.0
                next_t += bit_t
            u.append(bit)
    else:
        raise ValueError(f'unknown excitation signal {sig!r}')
    lo, hi = max(0.0, off - amp), off + amp
    prog = [(0.0, off * _PSI)] if settle > 0 else []
    prog += [(settle + t, min(max(off + amp * x, lo), hi) * _PSI) for t, x in zip(ts, u)]
    prog.append((settle + T, 0.0))
    return prog


_PSI = 6894.757293168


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
