"""The experiment file schema (``config/experiments.yaml`` and users' files), checked before
anything starts.  Plain Python, no rclpy; docs/experiments.md describes every key.

:func:`check_file` validates every experiment in a file and returns the entries with
defaults filled in; any error is one :class:`free_common.yaml_marks.FileError` line
``FILE:LINE: NAME.KEY: message`` (``./free experiment`` exits 2, nothing started).
"""
from __future__ import annotations

import re
from typing import Any, Dict, Optional, Tuple

from free_common.yaml_marks import FileError, Marked, load_marked, number, unknown_keys

KINDS = ('steps', 'trajectory', 'sweep', 'pressure_program', 'excitation', 'module')
SIGNALS = ('chirp', 'multisine', 'prbs')
P_MAX_PSI = 145.0             # the regulator's full scale (10 bar): no file may ask for more
MAX_POINTS = 10_000           # set-points / waypoints / program points per experiment
MAX_SAMPLES = 200_000         # samples of an excitation program (rate × duration)
MAX_DURATION = 36_000.0       # s
ANGLE_DEG = 720.0             # |set-point| bound, deg
NAME_RE = re.compile(r'^[A-Za-z][A-Za-z0-9_]*$')

COMMON = {'aliases', 'description', 'kind', 'params_set', 'rate', 'duration', 'p_max_psi', 'simulator'}
# the simulator stand-ins an experiment is defined with (--imu-profile / --regulator override them)
SIMULATOR = {'imu_profile': ('ideal', 'bno055', 'razor', 'vmu931'), 'regulator_profile': ('ideal', 'enfield_tr')}
CLOSED_LOOP = {'controller'}
GAINS = ('kp', 'ki', 'kd')
PER_KIND = {
    'steps': {'setpoints_deg', 'hold'} | CLOSED_LOOP,
    'trajectory': {'setpoints_deg', 'hold', 'move_time', 'waypoints'} | CLOSED_LOOP,
    'sweep': {'n_steps', 'hold', 'repeats', 'settle_fraction'},
    'pressure_program': {'points', 'hold'},
    'excitation': {'signal', 'offset_psi', 'amplitude_psi', 'f_min_hz', 'f_max_hz', 'n_tones', 'seed',
                   'settle'},
    'module': {'motions', 'pressure_psi', 'ramp_psi_per_s'},
}
DEFAULT_PARAMS_SET = 'thesis_sec6_2_40deg'


def check_file(path: str, text: Optional[str] = None,
               known_sets: Optional[set] = None) -> Dict[str, Dict[str, Any]]:
    """Validate every experiment in ``path``; returns {name: entry with defaults}.
    ``known_sets``: the parameter-set names an experiment's ``params_set`` may name
    (None: not checked here)."""
    m = load_marked(path, text)
    if not isinstance(m.data, dict) or not m.data:
        raise m.error((), 'expected a mapping of experiment names to experiments')
    if 'parameter_sets' in m.data:
        raise m.error(('parameter_sets',), 'this is a FREE parameter file: give it with --params')
    out = {}
    for name, entry in m.data.items():
        if not isinstance(name, str) or not NAME_RE.match(name):
            raise m.error((name,), 'experiment names are letters, digits and _ (starting with a letter)')
        out[name] = check_entry(m, name, entry, known_sets)
    return out


def check_entry(m: Marked, name: str, entry: Any, known_sets: Optional[set] = None) -> Dict[str, Any]:
    w: Tuple = (name,)
    if not isinstance(entry, dict):
        raise m.error(w, f'an experiment must be a mapping of keys, got {type(entry).__name__}')
    kind = entry.get('kind', 'steps')
    if kind not in KINDS:
        raise m.error(w + ('kind',), f'unknown kind {kind!r}; expected one of {", ".join(KINDS)}')
    unknown_keys(m, w, entry, COMMON | PER_KIND[kind])
    e: Dict[str, Any] = {'kind': kind}
    al = entry.get('aliases', [])
    if not isinstance(al, list) or not all(isinstance(a, str) for a in al):
        raise m.error(w + ('aliases',), 'must be a list of names')
    e['aliases'] = list(al)
    desc = entry.get('description', '')
    if not isinstance(desc, str):
        raise m.error(w + ('description',), 'must be text')
    e['description'] = desc
    ps = entry.get('params_set', DEFAULT_PARAMS_SET)
    if not isinstance(ps, str) or not ps:
        raise m.error(w + ('params_set',), f'must be a parameter set name, got {ps!r}')
    if known_sets is not None and ps not in known_sets:
        raise m.error(w + ('params_set',), f'missing parameter set {ps!r}; available: {", ".join(sorted(known_sets))}')
    e['params_set'] = ps
    if 'simulator' in entry:
        sim = entry['simulator']
        if not isinstance(sim, dict):
            raise m.error(w + ('simulator',), f'must be a mapping of {", ".join(SIMULATOR)}')
        unknown_keys(m, w + ('simulator',), sim, tuple(SIMULATOR))
        for k, v in sim.items():
            if v not in SIMULATOR[k]:
                raise m.error(w + ('simulator', k), f'must be one of {", ".join(SIMULATOR[k])}, got {v!r}')
        e['simulator'] = dict(sim)
    if 'rate' in entry:
        e['rate'] = number(m, w + ('rate',), entry['rate'], 1.0, 20000.0, unit='Hz')
    if 'duration' in entry:
        e['duration'] = number(m, w + ('duration',), entry['duration'], 0.0, MAX_DURATION, unit='s', lo_open=True)
    e['p_max_psi'] = number(m, w + ('p_max_psi',), entry.get('p_max_psi', 10.0 if kind != 'sweep' else 5.0),
                            0.0, P_MAX_PSI, unit='psi', lo_open=True)
    if kind in ('steps', 'trajectory'):
        ctl = entry.get('controller', {})
        if not isinstance(ctl, dict):
            raise m.error(w + ('controller',), 'must be a mapping of gains (kp, ki, kd)')
        unknown_keys(m, w + ('controller',), ctl, GAINS)
        e['controller'] = {k: number(m, w + ('controller', k), v, 0.0, 1e9) for k, v in ctl.items()}
    _KIND_CHECKS[kind](m, w, entry, e)
    return e


def _hold(m, w, entry, e, default):
    e['hold'] = number(m, w + ('hold',), entry.get('hold', default), 0.0, 3600.0, unit='s', lo_open=True)


def _list(m, w, v, what):
    if not isinstance(v, list) or not v:
        raise m.error(w, f'must be a non-empty list of {what}')
    if len(v) > MAX_POINTS:
        raise m.error(w, f'{len(v)} items; at most {MAX_POINTS}')
    return v


def _setpoints(m, w, entry, e):
    if 'setpoints_deg' not in entry:
        raise m.error(w, 'missing key setpoints_deg (list of angles, deg)')
    sp = _list(m, w + ('setpoints_deg',), entry['setpoints_deg'], 'angles (deg)')
    e['setpoints_deg'] = [number(m, w + ('setpoints_deg', i), x, -ANGLE_DEG, ANGLE_DEG, unit='deg')
                          for i, x in enumerate(sp)]


def _steps(m, w, entry, e):
    _setpoints(m, w, entry, e)
    _hold(m, w, entry, e, 3.0)


def _trajectory(m, w, entry, e):
    if 'waypoints' in entry:
        for k in ('setpoints_deg', 'move_time'):
            if k in entry:
                raise m.error(w + (k,), 'give waypoints or setpoints_deg/move_time, not both')
        wps = _list(m, w + ('waypoints',), entry['waypoints'], '[time s, angle deg] pairs')
        out, last = [], 0.0
        for i, wp in enumerate(wps):
            wi = w + ('waypoints', i)
            if not isinstance(wp, list) or len(wp) != 2:
                raise m.error(wi, f'a waypoint is [time s, angle deg], got {wp!r}')
            t = number(m, wi, wp[0], 0.0, MAX_DURATION, unit='s', lo_open=True)
            if t <= last:
                raise m.error(wi, f'waypoint times must increase strictly (and be > 0 s): {t:g} after {last:g}')
            out.append([t, number(m, wi, wp[1], -ANGLE_DEG, ANGLE_DEG, unit='deg')])
            last = t
        e['waypoints'] = out
        _hold(m, w, entry, e, 1.0)   # held after the last waypoint
        return
    _setpoints(m, w, entry, e)
    _hold(m, w, entry, e, 3.0)
    e['move_time'] = number(m, w + ('move_time',), entry.get('move_time', 1.5), 0.0, e['hold'], unit='s',
                            lo_open=True)


def _sweep(m, w, entry, e):
    _hold(m, w, entry, e, 2.0)
    e['n_steps'] = number(m, w + ('n_steps',), entry.get('n_steps', 5), 1, 1000, integer=True)
    e['repeats'] = number(m, w + ('repeats',), entry.get('repeats', 2), 1, 100, integer=True)
    e['settle_fraction'] = number(m, w + ('settle_fraction',), entry.get('settle_fraction', 0.5), 0.0, 1.0,
                                  hi_open=True)


def _timed(m, w, entry, key: str, noun: str, what: str, value) -> list:
    """``entry[key]``: [time s, value] pairs, times strictly increasing from 0 s; each value
    checked by ``value(where, v)``.  ``noun``: what one pair is called in the errors."""
    if key not in entry:
        raise m.error(w, f'missing key {key} (list of [time s, {what}])')
    items = _list(m, w + (key,), entry[key], f'[time s, {what}] pairs')
    out, last = [], -1.0
    for i, it in enumerate(items):
        wi = w + (key, i)
        if not isinstance(it, list) or len(it) != 2:
            raise m.error(wi, f'a {noun} is [time s, {what}], got {it!r}')
        t = number(m, wi, it[0], 0.0, MAX_DURATION, unit='s')
        if t <= last:
            raise m.error(wi, f'{noun} times must increase strictly from 0 s: {t:g} after {last:g}')
        out.append([t, value(wi, it[1])])
        last = t
    return out


def _pressure_program(m, w, entry, e):
    e['points'] = _timed(m, w, entry, 'points', 'point', 'pressure psi', lambda wi, v: number(
        m, wi, v, 0.0, e['p_max_psi'], unit='psi (p_max_psi)'))
    _hold(m, w, entry, e, 1.0)


def _excitation(m, w, entry, e):
    sig = entry.get('signal')
    if sig not in SIGNALS:
        raise m.error(w + ('signal',), f'must be one of {", ".join(SIGNALS)}, got {sig!r}')
    e['signal'] = sig
    if 'duration' not in e:
        raise m.error(w, 'missing key duration (s) of the excitation')
    for k in ('offset_psi', 'amplitude_psi', 'f_min_hz', 'f_max_hz'):
        if k not in entry:
            raise m.error(w, f'missing key {k}')
    pm = e['p_max_psi']
    e['offset_psi'] = number(m, w + ('offset_psi',), entry['offset_psi'], 0.0, pm, unit='psi')
    e['amplitude_psi'] = number(m, w + ('amplitude_psi',), entry['amplitude_psi'], 0.0, pm, unit='psi',
                                lo_open=True)
    lo, hi = e['offset_psi'] - e['amplitude_psi'], e['offset_psi'] + e['amplitude_psi']
    if hi > pm or lo < 0.0:
        raise m.error(w + ('amplitude_psi',), f'offset ± amplitude = [{lo:g}, {hi:g}] psi leaves [0, p_max_psi = '
                                             f'{pm:g}] psi')
    rate = e.setdefault('rate', 200.0)
    e['f_min_hz'] = number(m, w + ('f_min_hz',), entry['f_min_hz'], 0.0, rate / 2, unit='Hz', lo_open=True)
    e['f_max_hz'] = number(m, w + ('f_max_hz',), entry['f_max_hz'], e['f_min_hz'], rate / 2,
                           unit='Hz (f_min_hz .. rate/2)', lo_open=True)
    e['n_tones'] = number(m, w + ('n_tones',), entry.get('n_tones', 10), 1, 1000, integer=True)
    e['seed'] = number(m, w + ('seed',), entry.get('seed', 1), 0, 2**31 - 1, integer=True)
    e['settle'] = number(m, w + ('settle',), entry.get('settle', 1.0), 0.0, 600.0, unit='s')
    if rate * (e['duration'] + e['settle']) > MAX_SAMPLES:
        raise m.error(w + ('duration',), f'rate × (duration + settle) = {rate * (e["duration"] + e["settle"]):.0f} '
                                         f'samples; at most {MAX_SAMPLES}')


def _module(m, w, entry, e):
    from free_drivers.module.motions import VENT, motions
    names = list(motions()) + [VENT]

    def motion(wi, v):
        if v not in names:
            raise m.error(wi, f'unknown motion {v!r}; expected one of {", ".join(names)}')
        return v
    e['motions'] = _timed(m, w, entry, 'motions', 'motion', 'motion name', motion)
    e['pressure_psi'] = number(m, w + ('pressure_psi',), entry.get('pressure_psi', 5.0), 0.0, e['p_max_psi'],
                               unit='psi (p_max_psi)', lo_open=True)
    e['ramp_psi_per_s'] = number(m, w + ('ramp_psi_per_s',), entry.get('ramp_psi_per_s', 0.0), 0.0, 1e4,
                                 unit='psi/s')


_KIND_CHECKS = {'steps': _steps, 'trajectory': _trajectory, 'sweep': _sweep,
                'pressure_program': _pressure_program, 'excitation': _excitation, 'module': _module}


def parse_spec(spec: str) -> Tuple[str, Optional[str]]:
    """``PATH.yaml[:NAME]`` -> (path, NAME or None)."""
    from free_sim.params_file import parse_spec as _ps
    return _ps(spec)


def is_file_spec(spec: str) -> bool:
    path, _ = parse_spec(spec)
    return path.endswith(('.yaml', '.yml'))


def pick(path: str, table: Dict[str, Dict[str, Any]], name: Optional[str]) -> Tuple[str, Dict[str, Any]]:
    """One experiment of a checked file: ``name``, or the only one."""
    if name is None:
        if len(table) != 1:
            raise FileError(path, None, '', f'{len(table)} experiments: pick one with {path}:NAME '
                                            f'({", ".join(table)})')
        name = next(iter(table))
    if name not in table:
        for n, ent in table.items():
            if name in ent.get('aliases', []):
                return n, ent
        raise FileError(path, None, name, f'no such experiment; available: {", ".join(table)}')
    return name, table[name]
