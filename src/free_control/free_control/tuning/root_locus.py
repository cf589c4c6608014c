"""Root loci for one gain with the other two fixed (Eq. 3.25, thesis Figs. 3.3-3.5)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from free_control.tuning.plant import GAIN_NAMES, _ct, rotation_loop_for_gain


@dataclass
class RootLocus:
    which: str
    gains: np.ndarray                 # (n,)
    loci: np.ndarray                  # (n, 3) closed-loop poles for each gain
    open_loop_poles: np.ndarray
    open_loop_zeros: np.ndarray
    fixed: Dict[str, float]           # the two other gains
    loop: object = None               # the ct.TransferFunction num/den
    break_points: List[Tuple[float, float]] = field(default_factory=list)  # (s, K) on the real axis


def break_points(loop) -> List[Tuple[float, float]]:
    """Real break-away / break-in points ``(s, K)`` (K >= 0) of ``1 + K num/den = 0``:
    real roots of ``num den' - num' den = 0`` with ``K = -den(s)/num(s)``.  At a break-in
    point the branches become real: for the Kp locus it is the smallest Kp without
    oscillatory dominant poles."""
    num = np.asarray(loop.num[0][0], dtype=float)
    den = np.asarray(loop.den[0][0], dtype=float)
    poly = np.polysub(np.polymul(num, np.polyder(den)), np.polymul(np.polyder(num), den))
    out = []
    for r in np.roots(poly):
        if abs(r.imag) > 1e-6 * max(1.0, abs(r)):
            continue
        x = float(r.real)
        nv = np.polyval(num, x)
        if nv == 0.0:
            continue
        k = -np.polyval(den, x) / nv
        if k >= 0.0:
            out.append((x, float(k)))
    return sorted(out, key=lambda sk: sk[1])


def default_gain_range(which: str, nominal: float, n: int = 2000) -> np.ndarray:
    """0 plus log-spaced gains over six decades around ``nominal`` (or a generic range)."""
    centre = nominal if nominal > 0 else {'kp': 3e4, 'ki': 1e6, 'kd': 1e2}[which]
    return np.concatenate([[0.0], np.geomspace(centre * 1e-3, centre * 1e3, n)])


def root_locus(params, which: str, gains: Optional[Sequence[float]] = None,
               kp: float = 0.0, ki: float = 0.0, kd: float = 0.0) -> RootLocus:
    """Closed-loop poles as ``which`` varies over ``gains`` (ct.root_locus_map, Eq. 3.25)."""
    ct = _ct()
    loop = rotation_loop_for_gain(params, which, kp, ki, kd)
    nominal = {'kp': kp, 'ki': ki, 'kd': kd}[which]
    g = default_gain_range(which, nominal) if gains is None else np.asarray(gains, dtype=float)
    if g.ndim != 1 or g.size == 0 or not np.all(np.isfinite(g)) or np.any(g < 0):
        raise ValueError('gains must be a non-empty 1-D array of finite values >= 0')
    rl = ct.root_locus_map(loop, gains=g)
    fixed = {n: v for n, v in zip(GAIN_NAMES, (kp, ki, kd)) if n != which}
    return RootLocus(which, np.asarray(rl.gains, dtype=float), np.asarray(rl.loci, dtype=complex),
                     np.asarray(loop.poles()), np.asarray(loop.zeros()), fixed, loop,
                     break_points(loop))
