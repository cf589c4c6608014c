"""Figures (matplotlib, Agg backend): root loci, nonlinear check, linear steps."""
from __future__ import annotations

import os
from typing import Dict, Optional, Tuple

import numpy as np

from free_control.pid import PSI
from free_control.tuning.linear_step import _poly_step_response
from free_control.tuning.plant import _plant, characteristic_polynomial
from free_control.tuning.root_locus import RootLocus
from free_control.tuning.verify import NonlinearResult


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_root_locus(rl: RootLocus, path: str, mark: Optional[Dict[str, float]] = None,
                    title: Optional[str] = None) -> str:
    """Root-locus figure like thesis Figs. 3.3-3.5: full view and a zoom on the slow poles.
    ``mark``: {label: gain} closed-loop poles to highlight."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    loci = rl.loci
    ref_poles = np.asarray(rl.open_loop_poles)
    if mark:
        g0 = next(iter(mark.values()))
        ref_poles = np.roots(np.polyadd(rl.loop.den[0][0], g0 * np.asarray(rl.loop.num[0][0])))
    mags = np.sort(np.abs(ref_poles))
    zoom_r = 2.5 * max(float(mags[-2]) if mags.size > 1 else float(mags[-1]), 1.0)
    for ax, zoom in zip(axes, (False, True)):
        for j in range(loci.shape[1]):   # points, not lines: no branch-sorting artefacts
            ax.plot(loci[:, j].real, loci[:, j].imag, '.', ms=2.5)
        ax.plot(rl.open_loop_poles.real, rl.open_loop_poles.imag, 'kx', ms=9, label='open-loop poles')
        if rl.open_loop_zeros.size:
            ax.plot(rl.open_loop_zeros.real, rl.open_loop_zeros.imag, 'ko', mfc='none', ms=8, label='zeros')
        for label, g in (mark or {}).items():
            pts = np.roots(np.polyadd(rl.loop.den[0][0], g * np.asarray(rl.loop.num[0][0])))
            ax.plot(pts.real, pts.imag, 's', ms=7, label=f'{label} = {g:.4g}')
        ax.axvline(0, color='0.5', lw=0.8)
        ax.axhline(0, color='0.5', lw=0.8)
        ax.grid(True, alpha=0.4)
        ax.set_xlabel('Real axis (1/s)')
        ax.set_ylabel('Imaginary axis (1/s)')
        if zoom:
            r = zoom_r
            ax.set_xlim(-r, 0.2 * r)
            ax.set_ylim(-r, r)
            ax.set_title('zoom on the dominant poles')
        else:
            ax.set_title(title or f'root locus for {rl.which} '
                         + ', '.join(f'{k}={v:.4g}' for k, v in rl.fixed.items()))
    axes[0].legend(loc='best', fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_nonlinear(res: NonlinearResult, path: str, title: str = '') -> str:
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    axes[0].plot(res.t, np.degrees(res.phi), lw=2, label='rotation')
    axes[0].plot(res.t, np.degrees(res.phi_ref), 'r-', lw=1, label='reference')
    axes[0].set_ylabel('Rotation (deg)')
    axes[0].legend(loc='best')
    axes[1].plot(res.t, res.s * 1000.0, lw=2)
    axes[1].set_ylabel('Elongation (mm)')
    axes[2].plot(res.t, res.pressure / PSI, lw=2)
    axes[2].set_ylabel('Pressure (psi)')
    for ax in axes:
        ax.set_xlabel('Time (s)')
        ax.grid(True, alpha=0.4)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_linear_steps(params, gain_sets: Dict[str, Tuple[float, float, float]], step: float,
                      path: str) -> str:
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    pl = _plant(params)
    for label, (kp, ki, kd) in gain_sets.items():
        den = characteristic_polynomial(pl, kp, ki, kd)
        poles = np.roots(den)
        if not np.all(poles.real < 0):
            continue
        t = np.linspace(0, min(20.0, 10.0 / max(float(np.min(-poles.real)), 1e-3)), 3000)
        y = _poly_step_response([pl.actuated_gain * kp, pl.actuated_gain * ki], den, t) * step
        pr = _poly_step_response(np.polymul([kp, ki], [pl.inertia, pl.damping, pl.stiffness]), den, t)
        axes[0].plot(t, np.degrees(y), label=label)
        axes[1].plot(t, pr * abs(step) / PSI, label=label)
    axes[0].set_ylabel('|rotation| (deg)')
    axes[1].set_ylabel('Pressure (psi), linear, unclamped')
    for ax in axes:
        ax.set_xlabel('Time (s)')
        ax.grid(True, alpha=0.4)
        ax.legend(loc='best', fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
