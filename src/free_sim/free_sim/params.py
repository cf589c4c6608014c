"""Parameters of the lumped FREE model (thesis ch. 2, Sec. 3.2, Sec. 6.1-6.2) and their YAML sets.

Pure Python (no rclpy).  SI units throughout: m, rad, N, N·m, Pa, kg.

Sign convention (DESIGN.md): the winding angle Γ is *signed*.  With Γ < 0 the FREE
rotates positively (right-handed about the +s axis, fixed end -> end cap) when
pressurised, with Γ > 0 negatively (thesis Fig. 2.14: "the negative direction of rotation
is due to selection of a positive winding angle").
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import Any, Dict, List, Mapping, Optional

PARAMS_FILE = 'free_params.yaml'
_OPTIONAL = ('end_cap_inertia', 'external_force')
# not FREE model values: text, where the values came from, the sign check, and the
# regulator's lag (read by the simulator: free_sim.params_file.regulator_settings)
_IGNORED_KEYS = ('description', 'provenance', 'rotation_with_pressure', 'regulator_time_constant',
                 'regulator_dead_time', 'regulator_ramp_rate')
_BOTH_ANGLES = 'give either winding_angle (rad) or winding_angle_deg, not both'


@dataclass(frozen=True)
class FreeParams:
    """Geometry, elastomer constants and loads of one FREE, Eqs. (2.1)-(2.18).

    winding_angle    Γ, initial fibre winding angle, rad, signed, 0 < |Γ| < π/2
    length           L, initial (unpressurised) length, m
    radius           R, initial radius, m
    k_e, k_t         elastomer axial (N/m) / torsional (N·m/rad) stiffness, Eqs. (2.15)-(2.16)
    c_e, c_t         elastomer axial (N·s/m) / torsional (N·m·s/rad) damping
    end_cap_mass     m_l, kg (thesis App. A: 0.028)
    end_cap_inertia  I_l, kg·m², None -> m_l·R² (thesis App. A)
    external_force   F_l, N along +s, None -> gravity m_l·g (FREE hanging, cap below)
    external_moment  M_l, N·m about +s
    gravity          g, m/s², used only for the default F_l
    """

    winding_angle: float
    length: float
    radius: float
    k_e: float
    k_t: float
    c_e: float
    c_t: float
    end_cap_mass: float = 0.028
    end_cap_inertia: Optional[float] = None
    external_force: Optional[float] = None
    external_moment: float = 0.0
    gravity: float = 9.81

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in _OPTIONAL:
                continue
            numeric = isinstance(v, (int, float)) or hasattr(v, '__float__')
            if isinstance(v, bool) or not numeric:
                raise ValueError(f'FreeParams.{f.name} must be a number, got {v!r}')
            object.__setattr__(self, f.name, float(v))
        self.validate()

    # ------------------------------------------------------------------ derived values
    @property
    def inertia(self) -> float:
        """I_l: end_cap_inertia, or m_l·R² when not given (thesis App. A)."""
        if self.end_cap_inertia is None:
            return self.end_cap_mass * self.radius ** 2
        return self.end_cap_inertia

    @property
    def force_load(self) -> float:
        """F_l along +s: external_force, or the end-cap weight m_l·g when not given."""
        if self.external_force is None:
            return self.end_cap_mass * self.gravity
        return self.external_force

    @property
    def winding_angle_deg(self) -> float:
        return math.degrees(self.winding_angle)

    @property
    def handedness(self) -> int:
        """+1 if pressure rotates the FREE positively (Γ < 0), -1 otherwise (Γ > 0)."""
        return 1 if self.winding_angle < 0 else -1

    # ------------------------------------------------------------------ validation
    def validate(self) -> 'FreeParams':
        """Raise ValueError naming the first out-of-range value; return self when valid."""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is not None and not math.isfinite(v):
                raise ValueError(f'FreeParams.{f.name} must be finite, got {v!r}')
        g = abs(self.winding_angle)
        if not 0.0 < g < math.pi / 2:
            raise ValueError(
                f'winding_angle |Γ| must be in (0, 90°) (open interval), got '
                f'{math.degrees(self.winding_angle):.6g}° ({self.winding_angle!r} rad)')
        for name in ('length', 'radius', 'end_cap_mass'):
            if getattr(self, name) <= 0.0:
                raise ValueError(f'FreeParams.{name} must be > 0, got {getattr(self, name)!r}')
        if self.end_cap_inertia is not None and self.end_cap_inertia <= 0.0:
            raise ValueError(f'FreeParams.end_cap_inertia must be > 0 (or None for m_l·R²), '
                             f'got {self.end_cap_inertia!r}')
        for name in ('k_e', 'k_t', 'c_e', 'c_t'):
            if getattr(self, name) < 0.0:
                raise ValueError(f'FreeParams.{name} must be >= 0, got {getattr(self, name)!r}')
        return self

    # ------------------------------------------------------------------ (de)serialisation
    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> 'FreeParams':
        """Build from a mapping of field names; ``winding_angle_deg`` may replace ``winding_angle``.

        ``description``, ``provenance``, ``rotation_with_pressure`` and the regulator keys are
        not model values and are skipped; any other unknown key is an error (catches typos).
        """
        if not isinstance(d, Mapping):
            raise ValueError(f'FreeParams.from_dict needs a mapping, got {type(d).__name__}')
        names = [f.name for f in dataclasses.fields(cls)]
        kw: Dict[str, Any] = {}
        for key, value in d.items():
            if key in _IGNORED_KEYS:
                continue
            if key == 'winding_angle_deg':
                if 'winding_angle' in d:
                    raise ValueError(_BOTH_ANGLES)
                kw['winding_angle'] = math.radians(_number(key, value))
            elif key in names:
                kw[key] = value
            else:
                raise ValueError(f'unknown FREE parameter {key!r}; valid keys: '
                                 f'{", ".join(names + ["winding_angle_deg"])}')
        missing = [n for n in names[:7] if n not in kw]
        if missing:
            raise ValueError(f'missing FREE parameter(s): {", ".join(missing)}')
        return cls(**kw)

    def to_dict(self) -> Dict[str, Any]:
        """Plain dict of the fields (Γ in rad); ``from_dict(p.to_dict()) == p``."""
        return dataclasses.asdict(self)

    def replace(self, **changes) -> 'FreeParams':
        """Copy with some fields changed (validated); accepts ``winding_angle_deg`` too."""
        if 'winding_angle_deg' in changes:
            if 'winding_angle' in changes:
                raise ValueError(_BOTH_ANGLES)
            changes['winding_angle'] = math.radians(_number('winding_angle_deg',
                                                            changes.pop('winding_angle_deg')))
        return dataclasses.replace(self, **changes)


def _number(key, value) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{key} must be a number, got {value!r}') from None


# ---------------------------------------------------------------------- YAML parameter sets
def default_params_path() -> str:
    """Path of config/free_params.yaml: installed share dir first, then the source tree."""
    candidates = []
    try:  # lazily: the pure model must import without ROS
        from ament_index_python.packages import get_package_share_directory
        share = get_package_share_directory('free_sim')
        candidates.append(os.path.join(share, 'config', PARAMS_FILE))
    except Exception:  # ImportError, PackageNotFoundError (a LookupError), ...
        pass
    here = os.path.dirname(os.path.abspath(__file__))
    # colcon's install tree without ament_index (a plain Python on a laptop):
    # <prefix>/lib/pythonX.Y/site-packages/free_sim -> <prefix>/share/free_sim/config
    candidates.append(os.path.join(here, *[os.pardir] * 4, 'share', 'free_sim', 'config', PARAMS_FILE))
    candidates.append(os.path.join(os.path.dirname(here), 'config', PARAMS_FILE))   # the source tree
    for c in candidates:
        if os.path.isfile(c):
            return os.path.normpath(c)
    raise FileNotFoundError(f'{PARAMS_FILE} not found; looked in: {", ".join(candidates)}')


def _load_sets(path: Optional[str]) -> Dict[str, Any]:
    import yaml
    path = path or default_params_path()
    with open(path, 'r', encoding='utf-8') as fh:
        doc = yaml.safe_load(fh) or {}
    sets = doc.get('parameter_sets') if isinstance(doc, dict) else None
    if not isinstance(sets, dict):
        raise ValueError(f'{path}: expected a top-level mapping '
                         '"parameter_sets: {name: {...}}"')
    return sets


def available_parameter_sets(path: Optional[str] = None) -> List[str]:
    """Names of the parameter sets in the YAML file (file order)."""
    return list(_load_sets(path).keys())


def load_parameter_set(name: str, path: Optional[str] = None) -> FreeParams:
    """Load parameter set ``name`` from ``path`` (default: free_sim's config/free_params.yaml).

    Unknown name -> KeyError listing the available sets; bad values -> ValueError.
    """
    sets = _load_sets(path)
    if name not in sets:
        raise KeyError(f'unknown FREE parameter set {name!r}; '
                       f'available: {", ".join(sets) or "(none)"}')
    try:
        return FreeParams.from_dict(sets[name])
    except ValueError as exc:
        raise ValueError(f'parameter set {name!r}: {exc}') from None
