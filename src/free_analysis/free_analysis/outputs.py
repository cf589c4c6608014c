"""What a report writes: JSON and PNG files whole or not at all (a full disk leaves no truncated
file), one matplotlib figure set-up (Agg, no display), and plot decimation."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from free_analysis.bag.atomic import atomic_output


def clean_json(x):
    """NaN/inf -> None, numpy scalars -> Python, recursively."""
    if isinstance(x, dict):
        return {str(k): clean_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean_json(v) for v in x]
    if isinstance(x, np.ndarray):
        return clean_json(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


def write_json(path: Path, data) -> None:
    """Whole or not at all (free_analysis.bag.atomic): a full disk leaves no truncated JSON."""
    text = json.dumps(clean_json(data), indent=1, allow_nan=False) + '\n'
    with atomic_output(path, 'w', encoding='utf-8') as fh:
        fh.write(text)


def save_figure(fig, png: Path) -> None:
    """``fig.savefig(png)``, whole or not at all (no truncated PNG on a full disk)."""
    with atomic_output(png, 'wb') as fh:
        fig.savefig(fh, format='png')


def new_figure(ncols: int, nrows: int = 1, size=(15.0, 4.6)):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=size, dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def decimate(t, *xs, max_points: int = 20000):
    """Every k-th sample so that at most ``max_points`` are plotted (long rig sessions)."""
    t = np.asarray(t)
    k = max(1, int(np.ceil(t.size / max_points)))
    return (t[::k],) + tuple(np.asarray(x)[::k] for x in xs)
