"""The runs/* directories: their metrics.json figures, plots and curves (no rclpy).

Curves come from the run's bag through the project's fast reader (``free_analysis.bag.reader.read_bag``).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class RunInfo:
    name: str
    path: Path
    mtime: float
    metrics: dict
    plot: Path | None
    bag: Path | None

    def figures(self) -> str:
        """A one-line summary of metrics.json (experiment, per-step figures; a step the
        report judged not ok says why: oscillating, not settled, ...)."""
        m = self.metrics
        if not m:
            return 'no metrics.json'
        if 'error' in m:
            return str(m['error'])
        parts = [str(m.get('experiment', m.get('name', '')))]
        steps = m.get('steps') or []
        for k, st in enumerate(steps[:4]):
            if isinstance(st, dict):
                bits = []
                for key, unit, scale in (('rise_time_s', ' s', 1), ('overshoot_pct', ' %', 1),
                                         ('settling_time_s', ' s', 1),
                                         ('steady_state_error_rad', '°', 180.0 / math.pi)):
                    v = st.get(key)
                    if isinstance(v, (int, float)) and math.isfinite(v):
                        bits.append(f'{key.removesuffix("_s").removesuffix("_rad")}={v * scale:.3g}{unit}')
                if st.get('ok') is False and st.get('problems'):    # the report's verdict, in words
                    bits.append('NOT OK: ' + '; '.join(map(str, st['problems'])))
                parts.append(f'step {k + 1}: ' + ', '.join(bits))
        if not steps:
            flat = [f'{k}={v:.4g}' for k, v in m.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
            parts += flat[:6]
        return '; '.join(p for p in parts if p)


def list_runs(root: Path, limit: int = 50) -> list[RunInfo]:
    """Run directories under ``root`` (newest first): a bag/, metrics.json or plot.png."""
    root = Path(root)
    if not root.is_dir():
        return []
    out = []
    for d in root.iterdir():
        if not d.is_dir():
            continue
        bag = d / 'bag'
        metrics_path = d / 'metrics.json'
        plot = d / 'plot.png'
        if not (bag.exists() or metrics_path.exists() or plot.exists()):
            continue
        try:
            metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else {}
        except (OSError, ValueError):
            metrics = {'error': 'unreadable metrics.json'}
        out.append(RunInfo(d.name, d, d.stat().st_mtime, metrics if isinstance(metrics, dict) else {},
                           plot if plot.exists() else None, bag if bag.exists() else None))
    out.sort(key=lambda r: r.mtime, reverse=True)
    return out[:limit]


def _thin(t: np.ndarray, y: np.ndarray, max_points: int):
    if len(t) > max_points:
        step = int(np.ceil(len(t) / max_points))
        t, y = t[::step], y[::step]
    return t, y


def run_curves(run: RunInfo, max_points: int = 2000) -> dict:
    """{'rotation_deg': (t, y), 'reference_deg': ..., 'pressure_cmd_kpa': ..., 'pressure_kpa': ...,
    'extension_mm': ...} from the run's bag (free_analysis's fast reader); missing topics are skipped."""
    if run.bag is None:
        raise FileNotFoundError(f'{run.name}: no bag/')
    from free_analysis.bag.reader import read_bag  # numpy/rosbags: only when a run is opened
    data = read_bag(run.bag, verify=False)
    curves = {}

    def col(topic_suffix, column, scale, key):
        for topic in data:
            if topic.endswith('/' + topic_suffix):
                td = data[topic]
                if column in td and len(td):
                    t, y = _thin(td.t, td[column] * scale, max_points)
                    curves[key] = (t.tolist(), y.tolist())
                return

    col('rotation', 'rotation', 180.0 / math.pi, 'rotation_deg')
    col('reference', 'rotation', 180.0 / math.pi, 'reference_deg')
    col('pressure_cmd', 'fluid_pressure', 1e-3, 'pressure_cmd_kpa')
    col('pressure', 'fluid_pressure', 1e-3, 'pressure_kpa')
    col('extension', 'extension', 1e3, 'extension_mm')
    return curves
