"""Checking a FREE parameter file (the ``free_params.yaml`` schema) before anything starts,
the ``--params PATH.yaml[:SET]`` of the front ends.  Pure Python, no rclpy.
``./free identify`` writes this schema (free_analysis.identify.params_yaml).

Schema (docs/experiments.md, "Parameter files")::

    parameter_sets:
      NAME:
        description: text                      (optional)
        winding_angle_deg: -40.0               Γ, deg, signed, 0 < |Γ| < 90   (or winding_angle, rad)
        length: 0.12                           L, m
        radius: 0.007                          R, m
        k_e, k_t, c_e, c_t                     N/m, N·m/rad, N·s/m, N·m·s/rad, >= 0
        end_cap_mass: 0.028                    kg (default 0.028)
        end_cap_inertia: null                  kg·m² (null: m_l·R²)
        external_force: null                   N along +s (null: m_l·g)
        external_moment: 0.0                   N·m
        gravity: 9.81                          m/s²
        rotation_with_pressure: positive       optional: checked against the sign of Γ
        regulator_time_constant: 0.03          optional: the simulated regulator's lag τ, s
        regulator_dead_time: 0.0               optional: its dead time, s
        regulator_ramp_rate: 689476            optional: its slew limit, Pa/s
        provenance: {...}                      optional: who made these values (identify)

Errors are one :class:`free_common.yaml_marks.FileError` line: ``FILE:LINE: SET.KEY: …``.
"""
from __future__ import annotations

import math
import os
from typing import Any, Dict, Optional

from free_common.yaml_marks import FileError, Marked, is_number, load_marked, number, unknown_keys
from free_sim.params import FreeParams

# key: (lo, hi, unit, lo_open, required) — physical ranges wide enough for any bench FREE,
# narrow enough to catch a unit slip (cm for m, degrees in a radian key)
RANGES = {
    'length': (0.005, 2.0, 'm', False, True),
    'radius': (0.0005, 0.2, 'm', False, True),
    'k_e': (0.0, 1e7, 'N/m', False, True),
    'k_t': (0.0, 100.0, 'N·m/rad', False, True),
    'c_e': (0.0, 1e5, 'N·s/m', False, True),
    'c_t': (0.0, 100.0, 'N·m·s/rad', False, True),
    'end_cap_mass': (0.0, 10.0, 'kg', True, False),
    'external_moment': (-100.0, 100.0, 'N·m', False, False),
    'gravity': (0.0, 100.0, 'm/s²', False, False),
    'regulator_time_constant': (0.0, 10.0, 's', False, False),
    'regulator_dead_time': (0.0, 1.0, 's', False, False),
    'regulator_ramp_rate': (0.0, 1e9, 'Pa/s', True, False),
}
NULLABLE = {'end_cap_inertia': (0.0, 1.0, 'kg·m²', True), 'external_force': (-1e4, 1e4, 'N', False)}
REGULATOR_KEYS = ('regulator_time_constant', 'regulator_dead_time', 'regulator_ramp_rate')
OTHER_KEYS = ('description', 'winding_angle', 'winding_angle_deg', 'rotation_with_pressure', 'provenance')
KEYS = tuple(RANGES) + tuple(NULLABLE) + OTHER_KEYS


def parse_spec(spec: str) -> tuple[str, Optional[str]]:
    """``PATH.yaml[:NAME]`` -> (path, name or None).  A ``:`` after the last ``.yaml``/``.yml``."""
    for ext in ('.yaml:', '.yml:'):
        i = spec.rfind(ext)
        if i >= 0:
            return spec[:i + len(ext) - 1], spec[i + len(ext):] or None
    return spec, None


def check_set(m: Marked, name: str, entry: Any, partial: bool = False,
              undetermined: Optional[dict] = None) -> Dict[str, Any]:
    """Validate one parameter set; return it with plain floats.  ``partial``: the
    ruler-and-scale keys may be all that is given (no stiffness/damping required).
    ``undetermined``: the file's ``undetermined:`` section (``./free identify``): a null
    value listed there is refused with its reason and the data that would determine it."""
    w = ('parameter_sets', name)
    if not isinstance(entry, dict):
        raise m.error(w, f'a parameter set must be a mapping of keys, got {type(entry).__name__}')
    unknown_keys(m, w, entry, KEYS)
    for k, v in entry.items():
        if v is None and k in (undetermined or {}):
            u = undetermined[k] if isinstance(undetermined[k], dict) else {}
            raise m.error(w + (k,), f'{k} is undetermined ({u.get("reason")}; needs: {u.get("needs")}): '
                                    'give a value')
    out: Dict[str, Any] = {}
    if 'winding_angle' in entry and 'winding_angle_deg' in entry:
        raise m.error(w + ('winding_angle',), 'give either winding_angle (rad) or winding_angle_deg, not both')
    if 'winding_angle_deg' in entry:
        g = number(m, w + ('winding_angle_deg',), entry['winding_angle_deg'], -90.0, 90.0, unit='deg',
                   lo_open=True, hi_open=True)
        key, gr = 'winding_angle_deg', math.radians(g)
    elif 'winding_angle' in entry:
        v = entry['winding_angle']
        key = 'winding_angle'
        if is_number(v) and math.isfinite(v) and abs(v) >= math.pi / 2 and abs(v) < 90:
            raise m.error(w + (key,), f'is in rad and must be in (-π/2, π/2); {v!r} looks like degrees: '
                                      f'write winding_angle_deg: {v!r}')
        gr = number(m, w + (key,), v, -math.pi / 2, math.pi / 2, unit='rad', lo_open=True, hi_open=True)
    else:
        raise m.error(w, 'missing key winding_angle_deg (Γ, deg, signed: Γ < 0 rotates positively with pressure)')
    if gr == 0.0:
        raise m.error(w + (key,), 'Γ must not be 0 (the sign gives the direction of rotation)')
    out['winding_angle'] = gr
    if 'rotation_with_pressure' in entry:
        rot = entry['rotation_with_pressure']
        if rot not in ('positive', 'negative'):
            raise m.error(w + ('rotation_with_pressure',), f'must be positive or negative, got {rot!r}')
        expect = 'positive' if gr < 0 else 'negative'
        if rot != expect:
            raise m.error(w + (key,), f'sign convention: Γ = {math.degrees(gr):g}° rotates {expect}ly with '
                                      f'pressure but rotation_with_pressure says {rot}; flip the sign of Γ')
    for k, (lo, hi, unit, lo_open, required) in RANGES.items():
        if k in entry:
            out[k] = number(m, w + (k,), entry[k], lo, hi, unit=unit, lo_open=lo_open)
        elif required and not (partial and k in ('k_e', 'k_t', 'c_e', 'c_t')):
            raise m.error(w, f'missing key {k} ({unit})')
    for k, (lo, hi, unit, lo_open) in NULLABLE.items():
        if entry.get(k) is not None:
            out[k] = number(m, w + (k,), entry[k], lo, hi, unit=unit, lo_open=lo_open)
    if 'length' in out and 'radius' in out and out['radius'] >= out['length']:
        raise m.error(w + ('radius',), f'R = {out["radius"]:g} m is not below L = {out["length"]:g} m (units: m)')
    if 'description' in entry and not isinstance(entry['description'], str):
        raise m.error(w + ('description',), 'must be text')
    if 'provenance' in entry and not isinstance(entry['provenance'], dict):
        raise m.error(w + ('provenance',), 'must be a mapping')
    if not partial:
        try:
            FreeParams(**{k: v for k, v in out.items() if k not in REGULATOR_KEYS})
        except ValueError as exc:
            raise m.error(w, str(exc)) from None
    return out


def check_file(path: str, name: Optional[str] = None, partial: bool = False,
               text: Optional[str] = None) -> tuple[str, Dict[str, Any]]:
    """Validate ``path`` (every set; or ``text`` reported as ``path``) and pick set ``name``
    (or the only one).  Returns (set name, checked values).  Raises :class:`FileError`."""
    m = load_marked(path, text)
    doc = m.data
    if not isinstance(doc, dict) or 'parameter_sets' not in doc:
        raise m.error((), 'expected a top-level mapping "parameter_sets: {NAME: {...}}"')
    unknown_keys(m, (), doc, ('parameter_sets', 'undetermined'))
    sets = doc['parameter_sets']
    if not isinstance(sets, dict) or not sets:
        raise m.error(('parameter_sets',), 'must map set names to parameter sets (at least one)')
    und = doc.get('undetermined') if isinstance(doc.get('undetermined'), dict) else {}
    checked = {n: check_set(m, n, e, partial=partial, undetermined=und) for n, e in sets.items()}
    if name is None:
        if len(sets) != 1:
            raise m.error(('parameter_sets',), f'{len(sets)} sets: pick one with {path}:NAME '
                                               f'({", ".join(map(str, sets))})')
        name = next(iter(sets))
    if name not in sets:
        raise m.error(('parameter_sets',), f'missing parameter set {name!r}; available: '
                                           f'{", ".join(map(str, sets))}')
    return str(name), checked[name]


def regulator_settings(name: str, path: Optional[str]) -> Dict[str, float]:
    """The regulator keys of set ``name`` (``time_constant``, ``dead_time``), for the simulator."""
    from free_sim.params import _load_sets
    entry = _load_sets(path).get(name) or {}
    return {k[len('regulator_'):]: float(entry[k]) for k in REGULATOR_KEYS if entry.get(k) is not None}


def resolve_params_spec(spec: str, partial: bool = False) -> tuple[str, str]:
    """``--params PATH.yaml[:SET]`` -> (absolute path, set name), the file checked (every
    set: one bad set is a bad file).  Raises :class:`FileError` (one line)."""
    path, name = parse_spec(spec)
    if not path.endswith(('.yaml', '.yml')):
        raise FileError(spec, None, '', '--params takes a parameter file PATH.yaml or PATH.yaml:SET')
    path = os.path.abspath(os.path.expanduser(path))
    if not os.path.isfile(path):
        raise FileError(path, None, '', 'no such file')
    name, _ = check_file(path, name, partial=partial)
    return path, name
